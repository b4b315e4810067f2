# Supplement, Table "Image encoders" (tab:supmat:backbone_ablation)
# row: "ResNet101"
# paper: RayIoU sem / dyn / occ: 22.5 / 20.4 / 43.9; IoU sem / dyn / occ 20.5 / 12.3 / 53.9; FPS
#   12.5
# changes: encoder.backbone resnet101.a1_in1k (timm; pretrained weights from the hub cache)
# note: ImageNet weights (the supplement: ResNets pretrained on ImageNet; tag a1_in1k as
#   configs/model/queryocc_r50.yaml)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/backbone-resnet101.yaml
model:
  init_args:
    network:
      encoder:
        backbone: resnet101.a1_in1k
