"""dSLATE: entities (identity z, state s) from pixels, and the perception node."""
