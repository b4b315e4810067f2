# Supplement, Table "Pseudo-label source" (tab:samversion_ablation)
# row: "GroundedSAM v2"
# paper: RayIoU sem / dyn / occ: 24.0 / 22.1 / 45.5; IoU sem / dyn / occ 21.7 / 13.8 / 55.2
# changes: semantic pseudo-labels from GroundedSAM 2 (the same GroundingDINO boxes and prompts,
#   SAM 2.1 masks) in a cache of their own (data.init_args.pseudolabel_root)
# note: make the cache first: `queryocc-prep depth --provider metric3d ... --out
#   data/nuscenes/pseudolabels_grounded_sam2` (or copy the depth/ folder of the main cache) and
#   `queryocc-prep semantics --provider grounded_sam2 --sam2-checkpoint sam2.1_hiera_large.pt
#   ... --out data/nuscenes/pseudolabels_grounded_sam2` (docs/pseudolabels.md)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/pseudolabels-grounded-sam2.yaml
data:
  init_args:
    pseudolabel_root: data/nuscenes/pseudolabels_grounded_sam2
