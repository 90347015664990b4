# Figure 11: test success of every method on the Box Pusher, seeds 0-4, the paper's settings.
name: figure11
out: sweeps/figure11
grids:
  - tasks: [box-pusher]
    methods: [vigor, drex, bc-t, bcgmm-t, bc-s, bcgmm-s, gail]
    seeds: {from: 0, to: 4}
    demos: builtin
