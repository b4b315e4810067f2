# Supplement, Figure "BEV cell size" (fig:cell_size_plot)
# row: cell side 0.32 m
# paper: RayIoU sem 23.0, occ 44.7
# changes: lcs.grid_size 312: inner cells 2 K_hr / (beta grid_size) = 100 m / 312 = 0.3205 m (K_hr
#   40 m, beta 0.8 kept)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/cellsize-0.32m.yaml
model:
  init_args:
    network:
      lcs:
        grid_size: 312
