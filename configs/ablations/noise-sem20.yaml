# Supplement, Table "Pseudo-label noise" (tab:supmat:pseudo-label-noise)
# row: depth -, semantics 20%
# paper: RayIoU sem / dyn / occ: 22.4 / 19.0 / 45.1
# changes: 20% of the labelled semantic pixels flipped to another class
#   (supervision.label_flip_fraction)
# note: applied at load time to the pseudo-label cache (supervision/label_noise.py): per pixel,
#   keyed by the sample's seed, so drawn anew each sample and epoch; a flip goes to one of the 14
#   other trained classes uniformly, unknown (255) stays unknown; a perturbed inverse depth at or
#   below 1e-4 1/m leaves the pixel without depth
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/noise-sem20.yaml
data:
  init_args:
    supervision:
      label_flip_fraction: 0.2
