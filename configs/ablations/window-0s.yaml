# Supplement, Figure "Temporal window" (fig:temporal-window)
# row: window 0 s (Forward = Forward-Backward)
# paper: mIoU 18.8 (the figure's y axis: mIoU, not RayIoU)
# changes: offsets [0]: the input frame only
# note: the window read as seconds on each supervised side of the input frame, nuScenes keyframes
#   at 2 Hz (0.5 s = 1 keyframe); the recipe's +-3 keyframes (+-1.5 s) is not a point of the
#   figure
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/window-0s.yaml
data:
  init_args:
    supervision:
      offsets: [0]
