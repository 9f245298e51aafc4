# A Replica scene in the NICE-SLAM layout (or a folder written by `gsg synth`).
# gsg run -c configs/replica.yaml --set source.path=data/Replica/room0
source:
  type: replica
  path: data/Replica/room0   # results/, traj.txt; cam_params.json here or one folder up
  stride: 1
  start: 0
  end: null
  resize: null               # [width, height]; intrinsics are scaled
  depth_trunc: 0.0           # metres; 0 = keep all depth
  poses: ground_truth        # ground_truth | odometry | none
  instances: true            # read instances/ (ground-truth ids) when present
