# A TUM RGB-D sequence.
# gsg run -c configs/tum.yaml --set source.path=data/tum/rgbd_dataset_freiburg1_desk
source:
  type: tum
  path: data/tum/rgbd_dataset_freiburg1_desk   # rgb.txt, depth.txt, groundtruth.txt
  camera: auto          # fr1 | fr2 | fr3 | ros_default; auto reads 'freiburgN' in the folder name
  depth_scale: 5000.0
  max_dt: 0.02          # colour/depth association tolerance, seconds
  pose_max_dt: 0.02     # frame/ground-truth tolerance; frames beyond it get no pose
  undistort: false      # true: undistort with the preset's coefficients (fr1, fr2)
  poses: ground_truth
