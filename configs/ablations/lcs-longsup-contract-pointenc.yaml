# Main paper, Table "Lift-contract-splat components" (tab:ablations:lift-contract-splat)
# row: row 6, Long Sup. + Contract + Point Enc.
# paper: RayIoU sem / dyn / occ: 22.9 / 20.4 / 44.9
# changes: uniform depth bins; contraction, point encoding and full supervision range kept
# note: uniform depth bins use the code's LSS layout (64 bins, 1-45 m, LCSConfig.d_max_m); the
#   paper does not give the range of its uniform bins
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/lcs-longsup-contract-pointenc.yaml
model:
  init_args:
    network:
      lcs:
        depth_bins: uniform
        contraction: true
        point_encoding: true
data:
  init_args:
    supervision:
      max_range_m: null
