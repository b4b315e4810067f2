# Supplement, Figure "BEV cell size" (fig:cell_size_plot)
# row: cell side 1.28 m
# paper: RayIoU sem 18.6, occ 41.4
# changes: lcs.grid_size 78: inner cells 2 K_hr / (beta grid_size) = 100 m / 78 = 1.2821 m (K_hr
#   40 m, beta 0.8 kept)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/cellsize-1.28m.yaml
model:
  init_args:
    network:
      lcs:
        grid_size: 78
