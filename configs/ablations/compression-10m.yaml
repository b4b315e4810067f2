# Supplement, Table "Compression range" (tab:supmatcompressionrange)
# row: d_near, K_hr = 10 m
# paper: RayIoU sem / dyn / occ: 23.4 / 21.1 / 45.4
# changes: lcs.d_near_m and lcs.k_hr_m 10 m (grid_size and beta kept: inner cells 0.040 m)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/compression-10m.yaml
model:
  init_args:
    network:
      lcs:
        d_near_m: 10.0
        k_hr_m: 10.0
