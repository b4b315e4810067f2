# Main paper, Table "Supervision signals" (tab:ablations:supervision) and the supplement's
#   tab:supmat:ablations:supervision
# row: "Query-based +Feat." (Occ. + Sem. + Feat.)
# paper: RayIoU sem / dyn / occ: 24.0 / 22.0 / 45.7 (main table); the supplement's table gives
#   23.9 / 22.3 / 45.0, IoU sem / dyn / occ 21.5 / 13.5 / 55.5
# changes: VFM feature distillation on: supervision.use_vfm, decoder.vfm_dim 16 (lambda_vfm 0.5)
# note: needs VFM features in the pseudo-label cache (queryocc-prep vfm); 16 dims as
#   configs/model/queryocc_plus.yaml
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/supervision-query-feat.yaml
data:
  init_args:
    supervision:
      use_vfm: true
model:
  init_args:
    network:
      decoder:
        vfm_dim: 16
