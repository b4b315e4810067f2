# Supplement, Table "Image encoders" (tab:supmat:backbone_ablation)
# row: "ConvNeXt-Tiny"
# paper: RayIoU sem / dyn / occ: 22.2 / 19.7 / 43.9; IoU sem / dyn / occ 20.0 / 11.3 / 54.0; FPS
#   12.9
# changes: encoder.backbone convnext_tiny.dinov3_lvd1689m (timm; pretrained weights from the hub
#   cache)
# note: DINOv3 weights as the ConvNeXt-Base recipe (the paper does not name the pre-training of
#   its Tiny/Small variants)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/backbone-convnext-tiny.yaml
model:
  init_args:
    network:
      encoder:
        backbone: convnext_tiny.dinov3_lvd1689m
