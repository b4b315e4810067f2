# Supplement, Figure "Temporal window" (fig:temporal-window)
# row: "Forward-Backward", window 0.5 s
# paper: mIoU 20.5
# changes: offsets -1..+1
# note: the window read as seconds on each supervised side of the input frame, nuScenes keyframes
#   at 2 Hz (0.5 s = 1 keyframe); the recipe's +-3 keyframes (+-1.5 s) is not a point of the
#   figure
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/window-fb-0.5s.yaml
data:
  init_args:
    supervision:
      offsets: [-1, 0, 1]
