"""Spatial slots, the ``cpu`` preset's model and the shipped checkpoints: ``model.SpatialSlots``
and its ``config.SpatialSlotsConfig``; slot attention built around the core with positions and
spreads (``attention``; the arithmetic of its inference paths in ``infer``), the foreground
seeds (``seeds``), the tracking and identity terms (``objectives``), the conv encoder
(``encoder``) and the slot-relative decoder (``decoder``)."""
