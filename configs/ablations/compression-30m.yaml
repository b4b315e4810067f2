# Supplement, Table "Compression range" (tab:supmatcompressionrange)
# row: d_near, K_hr = 30 m
# paper: RayIoU sem / dyn / occ: 23.7 / 21.4 / 45.7
# changes: lcs.d_near_m and lcs.k_hr_m 30 m (grid_size and beta kept: inner cells 0.120 m)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/compression-30m.yaml
model:
  init_args:
    network:
      lcs:
        d_near_m: 30.0
        k_hr_m: 30.0
