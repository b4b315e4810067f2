# Supplement, Table "Pseudo-label noise" (tab:supmat:pseudo-label-noise)
# row: depth 5e-3, semantics 10%
# paper: RayIoU sem / dyn / occ: 22.0 / 19.5 / 43.4
# changes: Gaussian noise of std 5e-3 1/m on the pseudo depth's inverse
#   (supervision.inverse_depth_noise_std); 10% of the labelled semantic pixels flipped to another
#   class (supervision.label_flip_fraction)
# note: applied at load time to the pseudo-label cache (supervision/label_noise.py): per pixel,
#   keyed by the sample's seed, so drawn anew each sample and epoch; a flip goes to one of the 14
#   other trained classes uniformly, unknown (255) stays unknown; a perturbed inverse depth at or
#   below 1e-4 1/m leaves the pixel without depth
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/noise-depth5e-3-sem10.yaml
data:
  init_args:
    supervision:
      inverse_depth_noise_std: 5.0e-3
      label_flip_fraction: 0.1
