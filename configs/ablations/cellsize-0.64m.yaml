# Supplement, Figure "BEV cell size" (fig:cell_size_plot)
# row: cell side 0.64 m
# paper: RayIoU sem 21.7, occ 44.0
# changes: lcs.grid_size 156: inner cells 2 K_hr / (beta grid_size) = 100 m / 156 = 0.6410 m (K_hr
#   40 m, beta 0.8 kept)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/cellsize-0.64m.yaml
model:
  init_args:
    network:
      lcs:
        grid_size: 156
