# QueryOcc plus this project's two additions to the paper's recipe, applied over it:
#   queryocc-cli fit --config configs/queryocc.yaml --config configs/queryocc_extended.yaml
# (or over configs/queryocc_plus.yaml). Both concern pseudo depth beyond max_depth_m (180 m):
# a metric-depth network gives the sky its far limit, and the paper says nothing about it.
#  * free_space_rays: such a pixel still saw empty space up to max_depth_m, so its ray gives
#    negatives (their share of the negatives = the frame's share of such pixels) and no positive.
#    Without it nothing above the horizon is ever supervised as free.
#  * far_depth_targets: such a pixel is a depth target at its far depth, so the depth head's
#    infinity bin is trained ("nothing along this ray"); without it that bin never gets a target.
# The demo (configs/demo.yaml) keeps both on (SupervisionConfig's defaults); docs/datasets.md,
# "Supervision settings" > "The paper's recipe and this project's additions" says what each changed there.
data:
  init_args:
    supervision:
      free_space_rays: true
      far_depth_targets: true
