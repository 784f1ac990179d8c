"""The model config of SLATE, the ``paper`` preset's model (:class:`.model.Slate`, Table 5)."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..core.config import PATCH, ConfigError, ModelConfig
from .decoder import TransformerDecoderConfig
from .dvae import DVAEConfig

__all__ = ["SlateConfig"]


@dataclass(frozen=True)
class SlateConfig(ModelConfig):
    """SLATE under the transformer dynamics: dVAE tokens, slot attention over their embeddings
    and an autoregressive transformer decoder; the defaults are Table 5's."""

    kind: str = field(default="slate", init=False)
    dropout: float = 0.1  #: after the token embedding (Table 5)
    dvae: DVAEConfig = field(default_factory=DVAEConfig)
    decoder: TransformerDecoderConfig = field(default_factory=TransformerDecoderConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.patch != PATCH:
            raise ConfigError(f"the dVAE tokenises {PATCH}x{PATCH} patches; got "
                              f"patch={self.patch}")
