# An exported ScanNet scene (SensReader output).
# gsg run -c configs/scannet.yaml --set source.path=data/scannet/scene0000_00
source:
  type: scannet
  path: data/scannet/scene0000_00   # color/, depth/, pose/, intrinsic/
  intrinsics: color                 # colour K scaled to the depth resolution (or: depth)
  depth_scale: 1000.0               # millimetres
  stride: 1
  depth_trunc: 0.0
  poses: ground_truth               # frames with inf/NaN poses are skipped and counted
