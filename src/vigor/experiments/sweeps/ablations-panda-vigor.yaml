# Figures 12 (Planar) and 14 (Panda): ablations of VIGOR, seeds 0-2. Each variant changes one setting of
# the packaged config (appendix D); the values around the defaults are chosen in docs/decisions.md.
# "default" is VIGOR itself (the blue bar of the paper's figures).
name: ablations-panda-vigor
out: sweeps/ablations-panda-vigor
grids:
  - tasks: [panda-reacher]
    methods: [vigor]
    seeds: {from: 0, to: 2}
    demos: builtin
    variants:
      default: []
      angles: [descriptor=angles]
      jointwise: [descriptor=jointwise]
      raw: [data.demonstrations=raw]
      mlp: [discriminator.architecture=mlp]
      lstm: [discriminator.architecture=lstm]
      components-1: [policy.num_components=1]
      components-3: [policy.num_components=3]
      components-10: [policy.num_components=10]
      discriminators-1: [discriminator.num_discriminators=1]
      discriminators-3: [discriminator.num_discriminators=3]
      trajectory-loss: [discriminator.loss=trajectory]
      contexts-2: [data.num_train_contexts=2]
      contexts-4: [data.num_train_contexts=4]
      demos-1: [data.demos_per_context=1]
      demos-3: [data.demos_per_context=3]
      layers-2: [discriminator.layers=2]
      layers-4: [discriminator.layers=4]
      width-32: [discriminator.channels=32]
      width-128: [discriminator.channels=128]
