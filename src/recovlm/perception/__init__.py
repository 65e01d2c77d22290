"""Classical image processing used by the reference policies (no model, no simulator state)."""
