"""The gesture app's detection settings, shared by the app, its evaluation and the benchmarks."""
HANDS = ("palm", "fist", "vsign")
SCALES = 12
SCALE_FACTOR = 1.18            # 12 scales: windows of 24 to 24 x 1.18^11 = 147 pixels
MIN_NEIGHBORS = 3
