"""Hand-gesture recognition (the paper's section 2): boosted cascades of Joint Haar-like features."""
