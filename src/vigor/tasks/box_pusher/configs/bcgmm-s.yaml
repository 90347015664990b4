# BC-GMM(S) on the Box Pusher: the paper's settings (appendix E.2, Table 5; 5 components, 3000 epochs,
# entropy weight 1e-3). Training length is bc.epochs; `iterations` is not used by this method.
env:
  frame_stack: 1
bc:
  layers: 3
  width: 64
  num_components: 5
  train_mixture_weights: false
  learning_rate: 3.0e-4
  batch_size: 64
  entropy_weight: 1.0e-3
  epochs: 3000
  actions: sample
evaluation:
  samples_per_component: 5  # paper Table 1; every sample is simulated
  every: 1
