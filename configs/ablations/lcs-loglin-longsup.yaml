# Main paper, Table "Lift-contract-splat components" (tab:ablations:lift-contract-splat)
# row: row 3, Log-Lin. + Long Sup.
# paper: RayIoU sem / dyn / occ: 22.9 / 20.8 / 44.7
# changes: no contraction, no point encoding; log-linear bins and full supervision range kept
# note: long range without contraction: grid +-40 m linear, farther features clamped to the border
#   cells (lcs.out_of_range: clamp; the paper: "far away queries/features are mapped to the BEV
#   boundary"), supervision unrestricted
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/lcs-loglin-longsup.yaml
model:
  init_args:
    network:
      lcs:
        depth_bins: log_linear
        contraction: false
        range_m: 40.0
        out_of_range: clamp
        point_encoding: false
data:
  init_args:
    supervision:
      max_range_m: null
