# Supplement, Figure "Temporal window" (fig:temporal-window)
# row: "Forward", window 0.5 s
# paper: mIoU 19.0
# changes: offsets 0..+1 (forward only)
# note: the window read as seconds on each supervised side of the input frame, nuScenes keyframes
#   at 2 Hz (0.5 s = 1 keyframe); the recipe's +-3 keyframes (+-1.5 s) is not a point of the
#   figure
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/window-fwd-0.5s.yaml
data:
  init_args:
    supervision:
      offsets: [0, 1]
