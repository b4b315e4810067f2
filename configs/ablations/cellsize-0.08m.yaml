# Supplement, Figure "BEV cell size" (fig:cell_size_plot)
# row: cell side 0.08 m
# paper: RayIoU sem 23.7, occ 45.4
# changes: lcs.grid_size 1250: inner cells 2 K_hr / (beta grid_size) = 100 m / 1250 = 0.0800 m
#   (K_hr 40 m, beta 0.8 kept)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/cellsize-0.08m.yaml
model:
  init_args:
    network:
      lcs:
        grid_size: 1250
