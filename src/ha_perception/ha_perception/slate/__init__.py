"""SLATE, the ``paper`` preset's model (Table 5): ``model.Slate`` and its ``config.SlateConfig``,
the dVAE (``dvae``), the transformer decoder (``decoder``) and the optional identity term
(``identity``)."""
