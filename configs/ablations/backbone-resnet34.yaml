# Supplement, Table "Image encoders" (tab:supmat:backbone_ablation)
# row: "ResNet34"
# paper: RayIoU sem / dyn / occ: 20.8 / 17.8 / 43.1; IoU sem / dyn / occ 19.0 / 9.9 / 53.3; FPS
#   13.8
# changes: encoder.backbone resnet34.a1_in1k (timm; pretrained weights from the hub cache)
# note: ImageNet weights (the supplement: ResNets pretrained on ImageNet; tag a1_in1k as
#   configs/model/queryocc_r50.yaml)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/backbone-resnet34.yaml
model:
  init_args:
    network:
      encoder:
        backbone: resnet34.a1_in1k
