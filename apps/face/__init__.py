"""Face tracking with virtual make-up and hair (the paper's section 3). Groundwork: point matching."""
