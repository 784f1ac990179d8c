"""Tiny dSLATE configs shared by the perception tests (seconds to build and train on a CPU)."""
import dataclasses

from ha_perception.config import ModelConfig, SlateConfig, config_to_dict, named_config
from ha_perception.core.dynamics import DynamicsConfig
from ha_perception.core.slot_attention import SlotAttentionConfig
from ha_perception.slate.decoder import TransformerDecoderConfig
from ha_perception.slate.dvae import DVAEConfig
from ha_perception.spatial.attention import SpatialConfig

_CPU = named_config("cpu", "block-rearrange")[0]
#: the cpu preset (spatial slots, the shipped kind) on a tiny size
TINY = dataclasses.replace(
    _CPU, image_size=16, conv_hidden=8, token_dim=16,
    slots=dataclasses.replace(_CPU.slots, num_slots=3, slot_dim=12, z_dim=8, mlp_hidden=16),
    decoder=dataclasses.replace(_CPU.decoder, hidden=8, layers=1),
    dynamics=dataclasses.replace(_CPU.dynamics, layers=1, heads=2, hidden=16))
OPTS = {"batch_size": 2, "eval_interval": 2, "eval_episodes": 4, "threads": 1, "warmup_steps": 2}


def train_tiny(dataset, out, steps: int, model: ModelConfig | None = None, **options):
    """``train`` of ``model`` (default :data:`TINY`) on ``dataset`` (its own held-out sets too)
    for ``steps`` steps, with :data:`OPTS` and ``options``; returns the weights file."""
    from ha_perception.training.train import train

    return train(dataset, out, "cpu", "block-rearrange", {**OPTS, "steps": steps, **options},
                 val=str(dataset), gen=str(dataset), progress=False,
                 model_config=TINY if model is None else model)


SLOTS = SlotAttentionConfig(num_slots=3, iterations=2, slot_dim=16, z_dim=8, mlp_hidden=16)
DYN = DynamicsConfig(layers=1, heads=2, hidden=16)


def tiny(kind: str) -> ModelConfig:
    """Tiny configs of the two models: "slate" (the paper preset's kind) and "spatial" (cpu's)."""
    if kind == "slate":
        return SlateConfig(image_size=16, token_dim=16, dropout=0.0,
                           dvae=DVAEConfig(vocab_size=8, hidden=8, tau_steps=10), slots=SLOTS,
                           decoder=TransformerDecoderConfig(layers=1, heads=2, dropout=0.0),
                           dynamics=DYN)
    cpu, _ = named_config("cpu", "block-rearrange")
    return dataclasses.replace(
        cpu, image_size=16, conv_hidden=8, token_dim=16,
        spatial=dataclasses.replace(cpu.spatial, object_mass=16.0),
        slots=dataclasses.replace(cpu.slots, num_slots=3, slot_dim=12, z_dim=8, mlp_hidden=16,
                                  iterations=2),
        decoder=dataclasses.replace(cpu.decoder, hidden=8, layers=1), dynamics=DYN)


def format_4(cfg: ModelConfig) -> dict:
    """``cfg``'s model section as formats 4 and older wrote it: the fields of both models, the
    model named by three flags (``encoder``, ``decoder.kind``, ``spatial.enabled``)."""
    data = config_to_dict(cfg)
    spatial = data.pop("kind") == "spatial"
    data["decoder"]["kind"] = "relative" if spatial else "transformer"
    if spatial:
        data.update(encoder="conv", dropout=0.0, dvae=config_to_dict(DVAEConfig()))
        data["spatial"]["enabled"] = True
    else:
        data.update(encoder="dvae", conv_hidden=64, conv_layers=1, conv_kernel=5,
                    spatial={"enabled": False, **config_to_dict(SpatialConfig())})
    return data
