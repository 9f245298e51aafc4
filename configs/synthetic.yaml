# The default run, written out: the built-in synthetic room, oracle detector, offline embedder and
# classifier, the fastest renderer available here. `gsg run` with no -c uses exactly these.
# gsg run -c configs/synthetic.yaml --out out/demo
source:
  type: synthetic
  preset: medium      # small | medium | large
  seed: 0
  frames: 80
  width: 320
  height: 240
detector:
  type: ground_truth  # reads the instance image the synthetic source renders (never its ids)
segmenter:
  type: none          # the oracle detector already gives masks
embedder:
  type: label_text    # offline: features from label text (see docs/perception.md)
renderer:
  type: auto          # gsplat with CUDA, else the numba cpu backend, else torch_reference
llm:
  type: rules         # offline label -> category table
