# Main paper, Table "Supervision signals" (tab:ablations:supervision) and the supplement's
#   tab:supmat:ablations:supervision
# row: "Rendering only" (Occ. + Sem. + Feat. rendered; supplement "Rendering Supervision Details")
# paper: RayIoU sem / dyn / occ: 15.0 / 9.8 / 41.7; IoU sem / dyn / occ 13.8 / 9.8 / 53.8
# changes: model.init_args.supervision_mode rendering (the decoder alpha-composited along camera
#   rays of the pseudo points, 48 log-spaced + 32 importance samples, a 6-layer MLP of width 64
#   on rendered features for semantics; rendered depth, semantics and VFM supervised), VFM
#   distillation on (the row's Feat.: supervision.use_vfm, decoder.vfm_dim 16); 8192 rays per
#   sample (x 80 samples: about the decode budget of the recipe's 800k queries; the paper gives
#   no count)
# note: needs VFM features in the pseudo-label cache (queryocc-prep vfm); the depth-bin loss of
#   the lift stays on, as in every row
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/supervision-rendering-only.yaml
data:
  init_args:
    supervision:
      use_vfm: true
      render_rays: 8192
model:
  init_args:
    supervision_mode: rendering
    network:
      decoder:
        vfm_dim: 16
