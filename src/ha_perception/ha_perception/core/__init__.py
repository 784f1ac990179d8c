"""What dSLATE's two models share: the slot-attention core (``slot_attention``), the filter of
Eq. 1 with its loss weights (``slot_filter``), the transformer dynamics (``dynamics``) and the
fields of every model config (``config``). Imports nothing of the rest of the package."""
