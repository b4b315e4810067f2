# Supplement, Figure "Temporal window" (fig:temporal-window)
# row: "Forward-Backward", window 2 s
# paper: mIoU 20.9
# changes: offsets -4..+4
# note: the window read as seconds on each supervised side of the input frame, nuScenes keyframes
#   at 2 Hz (0.5 s = 1 keyframe); the recipe's +-3 keyframes (+-1.5 s) is not a point of the
#   figure
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/window-fb-2s.yaml
data:
  init_args:
    supervision:
      offsets: [-4, -3, -2, -1, 0, 1, 2, 3, 4]
