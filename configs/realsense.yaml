# A live Intel RealSense camera (D4xx). Needs pyrealsense2 (pip install 'gsg[realsense]') and,
# on Linux, libusb (the system's, or the libusb-package wheel that extra installs).
# gsg record --out lab.mcap -c configs/realsense.yaml --frames 300
source:
  type: realsense
  width: 640
  height: 480
  fps: 30
  serial: ""          # empty: the first camera found
  warmup: 15          # frames dropped while auto-exposure settles
  max_frames: 0       # 0: until interrupted
  depth_trunc: 0.0
# Playing a recording back instead:
# source:
#   type: realsense_bag
#   path: lab.bag     # .bag, or .db3 from librealsense >= 2.57
#   max_dt: null      # colour/depth pairing tolerance, s; null: one frame period
