# Supplement, Table "Image encoders" (tab:supmat:backbone_ablation)
# row: "ConvNeXt-Small"
# paper: RayIoU sem / dyn / occ: 22.8 / 20.6 / 44.3; IoU sem / dyn / occ 20.5 / 12.3 / 54.1; FPS
#   12.0
# changes: encoder.backbone convnext_small.dinov3_lvd1689m (timm; pretrained weights from the hub
#   cache)
# note: DINOv3 weights as the ConvNeXt-Base recipe (the paper does not name the pre-training of
#   its Tiny/Small variants)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/backbone-convnext-small.yaml
model:
  init_args:
    network:
      encoder:
        backbone: convnext_small.dinov3_lvd1689m
