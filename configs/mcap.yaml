# A ROS 2 recording (mcap), e.g. one written by `gsg record`.
# gsg sources inspect -c configs/mcap.yaml --set source.path=lab.mcap --json
source:
  type: mcap
  path: recording.mcap
  color_topic: ""          # empty: detected (the one Image/CompressedImage topic without "depth")
  depth_topic: ""          # empty: detected (the image topic with "depth", preferring "aligned")
  camera_info_topic: ""    # empty: the CameraInfo topic nearest the colour topic
  depth_camera_info_topic: ""  # empty: the CameraInfo beside the depth topic, if any
  depth_aligned: null      # null: decided from the topics; true: depth is in the colour camera
  color_from_depth: null   # 16 numbers, T_color_depth, where neither /tf nor the file gives it
  pose_topic: ""           # Odometry or PoseStamped; empty: the only one, or none
  world_frame: ""          # set both to take poses from the TF chain instead
  camera_frame: ""
  body_to_camera: null     # 16 numbers, T_body_camera, when poses are of the body not the camera
  max_dt: 0.02             # colour/depth pairing tolerance, seconds
  pose_max_dt: 0.05        # beyond it a frame has no pose and the tracker estimates it
  pose_source: odometry    # odometry (refined by tracking) | ground_truth
  depth_scale: 1000.0      # 16UC1 units per metre
