"""Face tracking with virtual make-up and hairstyle simulation (the paper's section 3): ``cellsim run face``.
See docs/FACE.md."""
