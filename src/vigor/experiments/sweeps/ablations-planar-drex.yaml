# Figure 13: ablations of EM+D-REX on the Planar Reacher, seeds 0-2: its Table 3 parameters and the
# number of EM components, one setting per variant (values in docs/decisions.md). "default" is EM+D-REX
# itself (the orange bar of the paper's figures).
name: ablations-planar-drex
out: sweeps/ablations-planar-drex
grids:
  - tasks: [planar-reacher]
    methods: [drex]
    seeds: {from: 0, to: 2}
    demos: builtin
    variants:
      default: []
      em-components-1: [drex.em_components=1]
      em-components-5: [drex.em_components=5]
      base-noise-0.1: [drex.base_noise=0.1]
      base-noise-1.0: [drex.base_noise=1.0]
      noise-levels-3: [drex.noise_levels=3]
      noise-levels-10: [drex.noise_levels=10]
      max-noise-2: [drex.max_noise_multiplier=2]
      max-noise-10: [drex.max_noise_multiplier=10]
      reward-scale-10: [drex.reward_alpha=10]
      reward-scale-1000: [drex.reward_alpha=1000]
