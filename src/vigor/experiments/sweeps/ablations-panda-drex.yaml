# Figure 15: ablations of EM+D-REX on the Panda Reacher, seeds 0-2: its Table 3 parameters and the number
# of EM components, one setting per variant (values in docs/decisions.md).
name: ablations-panda-drex
out: sweeps/ablations-panda-drex
grids:
  - tasks: [panda-reacher]
    methods: [drex]
    seeds: {from: 0, to: 2}
    demos: builtin
    variants:
      default: []
      em-components-3: [drex.em_components=3]
      em-components-5: [drex.em_components=5]
      base-noise-0.1: [drex.base_noise=0.1]
      base-noise-1.0: [drex.base_noise=1.0]
      noise-levels-5: [drex.noise_levels=5]
      noise-levels-20: [drex.noise_levels=20]
      max-noise-5: [drex.max_noise_multiplier=5]
      max-noise-20: [drex.max_noise_multiplier=20]
      reward-scale-100: [drex.reward_alpha=100]
      reward-scale-10000: [drex.reward_alpha=10000]
