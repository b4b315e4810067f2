# Supplement, Table "Image encoders" (tab:supmat:backbone_ablation)
# row: "ResNet50"
# paper: RayIoU sem / dyn / occ: 22.0 / 19.3 / 43.7; IoU sem / dyn / occ 19.6 / 11.1 / 52.0; FPS
#   13.2
# changes: the model block replaced by configs/model/queryocc_r50.yaml (resnet50.a1_in1k,
#   ImageNet; everything else as configs/model/queryocc.yaml)
# run: queryocc-cli fit --config configs/queryocc.yaml \
#        --config configs/ablations/backbone-resnet50.yaml
model: ../model/queryocc_r50.yaml
