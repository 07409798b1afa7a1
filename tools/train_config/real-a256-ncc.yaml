# Issue 25: the fork real-a256-nc (normal term, bfloat16 autocast) with its two drifts answered, continued from
# runs/real-a256-nc/last.pt (--init-from; session 22, 2026-12-25).
# - The normal and edge terms' 128 triangles per pair are drawn by count, not by area (train.edge_faces_by): FNC
#   (SPEC 7) is a mean over faces, and on the low-poly real animals the small dense faces of the release handle
#   regions (head, tail, feet) are 43 % of the faces (tools/normals_by_region.py on val-real, docs/MODEL.md), where
#   area-weighted draws put few triangles and where the network alone is roughest (handle faces 0.132 against
#   0.092 elsewhere, mean 1 - n . n').
# - A third of the pairs real instead of half: under real_share 0.5 synthquad val's network l2 went from 0.93 at
#   step 29,500 (the default) to 1.1-1.2 (the runs' own validations, 8 pairs a handle set), and the second export
#   rule failed on synthquad val (1.073x the default's refined l2 against the 1.02x allowed).
# - best.pt only among validations with synthquad val l2 + val free l2 <= 0.0108, 1.05x the default's 0.010305
#   on the same validation pairs (step 29,500 of runs/real-a256: 0.000933 + 0.009372): the export rule's (b) in
#   training's own terms.
name: real-a256-ncc
base: real-a256-nc.yaml
train: {w_normal: 0.05, autocast: bfloat16, edge_faces_by: count, real_share: 0.35, selection_val_max: 0.0108}
