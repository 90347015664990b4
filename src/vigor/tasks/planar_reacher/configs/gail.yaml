# GAIL on the Planar Reacher: the paper's settings (appendix E.2, Table 8). Training length is
# gail.total_timesteps (rounds of gail.n_steps x gail.num_envs PPO steps); `iterations` is not used.
env:
  frame_stack: 5
  target_encoding: true
gail:
  total_timesteps: 1000000
  n_steps: 256  # x num_envs 8 = 2048 steps per round, the paper's code's 1 environment x 2048
  num_envs: 8
  policy_layers: 2
  policy_width: 32
  policy_batch_size: 128
  policy_epochs: 10
  policy_learning_rate: 3.0e-4
  discriminator_layers: 2
  discriminator_width: 32
  discriminator_batch_size: 128
  discriminator_learning_rate: 1.0e-3  # imitation's default, kept by the paper's code (its text: 3e-4)
  discriminator_updates: 2  # imitation's default, kept by the paper's code
  normalize: obs_reward  # the paper's code's imitation: VecNormalize on observations and rewards
  log_std_init: 0.0  # SB3's default, as the paper's code
  contexts: train
  actions: mean
evaluation:
  samples_per_component: 100
  every: 8  # of the rounds (and after the last)
