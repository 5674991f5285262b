"""Marker-less full-body motion capture by tree-based filtering (the paper's section 4).

Pieces: ``bvh`` (motion files), ``body`` (MakeHuman CC0 body models), ``skin`` (posing a body by a BVH
frame), ``render`` (part-labelled silhouettes, an SPE kernel), ...
"""
