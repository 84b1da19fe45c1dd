# `flow compare graphs/compare-primitives.yaml`: the primitive-shape study's comparison —
# the MLP (6-15-3) and an RBF network (20 Gaussian units) on the projection descriptor
# against PointNet on the raw points (each view turned into its principal axes first,
# `align: pca`, as in `graphs/primitives-pointnet.yaml`), each trained on partial views of
# `aps_error` and tested on partial views of `ycb_similar`, 10 trials (each retrains with a
# new seed), with a two-sided Mann–Whitney U test per score as the study reported.
# `--report DIR` draws the box plots. PointNet dominates the time (about 20 s per epoch
# on 2 cores at width 0.25).
# Other training sets: `--set train.set=aps_clean` or `ycb_similar`.
flow: 1
name: compare-primitives
seed: 11
classes: [box, cylinder, sphere]
source: {plugin: sim.primitives, params: {set: ycb_similar, partial: true}}
train: {plugin: sim.primitives, params: {set: aps_error, partial: true}}
nodes:
  - {id: whole,      plugin: cluster.whole}
  - {id: projection, plugin: describe.projection}
  - {id: classify,   plugin: classify.mlp, params: {features: [projection], hidden: 15}}
  - {id: recognition, plugin: evaluate.recognition}
  - {id: out,        plugin: io.results, params: {dir: out/compare-primitives}}
compare:
  trials: 10
  variants:
    mlp: {node: classify, plugin: classify.mlp, params: {features: [projection], hidden: 15}}
    rbf: {node: classify, plugin: classify.rbf, params: {features: [projection], centres: 20}}
    pointnet: {node: classify, plugin: classify.pointnet, params: {points: 1000, align: pca, augment: {rotate: false}, width: 0.25, epochs: 20}}
