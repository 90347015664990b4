# Figure 6: test success of every method on the Planar and the Panda Reacher, seeds 0-4, the paper's
# settings (each method's packaged config). The paper trains on human demonstrations: import them
# (vigor demos import-original ...) and point `demos` at the dataset files, e.g.
#   demos: {planar-reacher: /data/planar-human.npz, panda-reacher: /data/panda-human.npz}
name: figure6
out: sweeps/figure6
grids:
  - tasks: [planar-reacher, panda-reacher]
    methods: [vigor, drex, bc-t, bcgmm-t, bc-s, bcgmm-s, gail]
    seeds: {from: 0, to: 4}
    demos: builtin
