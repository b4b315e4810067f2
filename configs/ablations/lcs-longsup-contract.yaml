# Main paper, Table "Lift-contract-splat components" (tab:ablations:lift-contract-splat)
# row: row 5, Long Sup. + Contract
# paper: RayIoU sem / dyn / occ: 22.5 / 20.3 / 44.3
# changes: uniform depth bins, no point encoding; contraction and full supervision range kept
# note: uniform depth bins use the code's LSS layout (64 bins, 1-45 m, LCSConfig.d_max_m); the
#   paper does not give the range of its uniform bins
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/lcs-longsup-contract.yaml
model:
  init_args:
    network:
      lcs:
        depth_bins: uniform
        contraction: true
        point_encoding: false
data:
  init_args:
    supervision:
      max_range_m: null
