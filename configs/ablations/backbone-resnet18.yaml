# Supplement, Table "Image encoders" (tab:supmat:backbone_ablation)
# row: "ResNet18"
# paper: RayIoU sem / dyn / occ: 20.4 / 17.4 / 42.0; IoU sem / dyn / occ 18.3 / 9.7 / 51.6; FPS
#   14.1
# changes: encoder.backbone resnet18.a1_in1k (timm; pretrained weights from the hub cache)
# note: ImageNet weights (the supplement: ResNets pretrained on ImageNet; tag a1_in1k as
#   configs/model/queryocc_r50.yaml)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/backbone-resnet18.yaml
model:
  init_args:
    network:
      encoder:
        backbone: resnet18.a1_in1k
