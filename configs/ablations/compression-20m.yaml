# Supplement, Table "Compression range" (tab:supmatcompressionrange)
# row: d_near, K_hr = 20 m
# paper: RayIoU sem / dyn / occ: 23.5 / 21.2 / 45.8
# changes: lcs.d_near_m and lcs.k_hr_m 20 m (grid_size and beta kept: inner cells 0.080 m)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/compression-20m.yaml
model:
  init_args:
    network:
      lcs:
        d_near_m: 20.0
        k_hr_m: 20.0
