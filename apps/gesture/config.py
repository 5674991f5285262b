"""The gesture app's detection settings, shared by the app, its evaluation and the benchmarks."""
HANDS = ("palm", "fist", "vsign")
SCALES = 12
SCALE_FACTOR = 1.18            # 12 scales: windows of 24 to 24 x 1.18^11 = 147 pixels
MIN_NEIGHBORS = 3
VALIDATION_SEED = 101           # the frames operating points are chosen on (the evaluation's are seed 11)
FRAME_FP_BUDGET = 0.1          # false positives per frame, all detectors together, at the chosen points
ARBITRATION_IOU = 0.3          # a hand box overlapping another hand detector's better-supported box is dropped


def operating_points(cascades) -> dict:
    """Each detector's minNeighbors: the one chosen for it on validation frames (its file's
    ``meta.min_neighbors``, written by ``cellsim eval gesture --choose``), else ``MIN_NEIGHBORS``."""
    return {c.name: int(c.meta.get("min_neighbors", MIN_NEIGHBORS)) for c in cascades}
