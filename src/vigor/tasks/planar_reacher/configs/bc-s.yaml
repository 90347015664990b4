# BC(S) on the Planar Reacher: the paper's settings (appendix E.2, Table 4; 3000 epochs, entropy weight 1e-3).
# Training length is bc.epochs (passes over the expert transitions); `iterations` is not used by this method.
env:
  frame_stack: 1
  target_encoding: false
bc:
  layers: 2
  width: 64
  num_components: 1
  train_mixture_weights: false
  learning_rate: 3.0e-4
  batch_size: 128
  entropy_weight: 1.0e-3
  epochs: 3000
  actions: mean
evaluation:
  samples_per_component: 100
  every: 1
