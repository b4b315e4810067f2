# Main paper, Table "Supervision signals" (tab:ablations:supervision) and the supplement's
#   tab:supmat:ablations:supervision
# row: "Query + Rendering" (Occ. + Sem. + Feat. + Rend.)
# paper: RayIoU sem / dyn / occ: 23.3 / 21.3 / 45.6; IoU sem / dyn / occ 21.2 / 13.1 / 55.1
# changes: model.init_args.supervision_mode query+rendering (the recipe's query losses plus the
#   rendering losses of supervision-rendering-only.yaml, summed), VFM distillation on
#   (supervision.use_vfm, decoder.vfm_dim 16), 8192 rays per sample
# note: needs VFM features in the pseudo-label cache (queryocc-prep vfm)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/supervision-query-rendering.yaml
data:
  init_args:
    supervision:
      use_vfm: true
      render_rays: 8192
model:
  init_args:
    supervision_mode: query+rendering
    network:
      decoder:
        vfm_dim: 16
