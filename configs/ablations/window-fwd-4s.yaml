# Supplement, Figure "Temporal window" (fig:temporal-window)
# row: "Forward", window 4 s
# paper: mIoU 19.8
# changes: offsets 0..+8 (forward only)
# note: the window read as seconds on each supervised side of the input frame, nuScenes keyframes
#   at 2 Hz (0.5 s = 1 keyframe); the recipe's +-3 keyframes (+-1.5 s) is not a point of the
#   figure
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/window-fwd-4s.yaml
data:
  init_args:
    supervision:
      offsets: [0, 1, 2, 3, 4, 5, 6, 7, 8]
