# The paper's perception chain with real models: YOLO-World boxes, SAM masks, CLIP features.
# Export the models first (docs/models.md); nothing is downloaded at run time except open_clip
# weights named by a hub tag (use pretrained: /path/to/checkpoint offline).
# gsg detect photo.jpg -c configs/open_vocabulary.yaml --out overlay.png
# gsg run -c configs/open_vocabulary.yaml --set source.type=replica --set source.path=data/room0
detector:
  type: yolo_world
  model: models/yolov8s-worldv2.onnx
  score_threshold: 0.1
  nms_iou: 0.5
segmenter:
  type: sam
  encoder: models/sam_vit_h_encoder.onnx
  decoder: models/sam_vit_h_decoder.onnx
embedder:
  type: clip
  model_name: ViT-H-14
  pretrained: laion2b_s32b_b79k
