# Main paper, Table "Lift-contract-splat components" (tab:ablations:lift-contract-splat)
# row: row 2, Log-Lin.
# paper: RayIoU sem / dyn / occ: 21.7 / 19.0 / 43.6
# changes: no contraction, no point encoding, short supervision range (40 m); log-linear bins kept
# note: short range: no contraction, grid +-40 m linear (625 cells: 0.128 m, finer than the
#   contracted 0.16 m); features beyond +-40 m dropped from the splat (lcs.out_of_range: drop,
#   as LSS); no query beyond 40 m |x|/|y| (supervision.max_range_m: the near part of a far
#   point's ray still gives negatives)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/lcs-loglin.yaml
model:
  init_args:
    network:
      lcs:
        depth_bins: log_linear
        contraction: false
        range_m: 40.0
        out_of_range: drop
        point_encoding: false
data:
  init_args:
    supervision:
      max_range_m: 40.0
