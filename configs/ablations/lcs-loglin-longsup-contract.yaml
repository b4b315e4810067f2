# Main paper, Table "Lift-contract-splat components" (tab:ablations:lift-contract-splat)
# row: row 4, Log-Lin. + Long Sup. + Contract
# paper: RayIoU sem / dyn / occ: 23.1 / 21.1 / 44.9
# changes: no point encoding (raw p_d * eps features, as LSS)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/lcs-loglin-longsup-contract.yaml
model:
  init_args:
    network:
      lcs:
        depth_bins: log_linear
        contraction: true
        point_encoding: false
data:
  init_args:
    supervision:
      max_range_m: null
