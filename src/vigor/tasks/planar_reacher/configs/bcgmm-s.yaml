# BC-GMM(S) on the Planar Reacher: the paper's settings (appendix E.2, Table 5; 5 components, 3000 epochs,
# entropy weight 1e-3). Training length is bc.epochs; `iterations` is not used by this method.
env:
  frame_stack: 5
  target_encoding: false
bc:
  layers: 2
  width: 64
  num_components: 5
  train_mixture_weights: true
  learning_rate: 3.0e-4
  batch_size: 64
  entropy_weight: 1.0e-3
  epochs: 3000
  actions: sample
evaluation:
  samples_per_component: 100
  every: 1
