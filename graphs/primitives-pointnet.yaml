# The primitive-shape study with PointNet: boxes, cylinders and spheres told apart from
# their raw points. Trained on partial views of the artificial set with point noise
# (`aps_error`: 591 shapes), tested on partial views of the 28 YCB-like object sizes
# (`ycb_similar`: 560 clouds), as `graphs/primitives.yaml` does for the MLP.
# Each view is expressed in its principal axes before the network sees it (`align: pca`:
# largest spread along x, each axis towards the side of positive third moment), so the
# network need not learn the views' random orientations from 591 examples; the rotation
# augmentation is off, as it would undo that frame. Without the alignment PointNet reaches
# 0.75–0.78 here (docs/performance.md, "Deep classifiers").
flow: 1
name: primitives-pointnet
seed: 11
classes: [box, cylinder, sphere]
source: {plugin: sim.primitives, params: {set: ycb_similar, partial: true}}
train: {plugin: sim.primitives, params: {set: aps_error, partial: true}}
nodes:
  - {id: whole,      plugin: cluster.whole}
  - {id: classify,   plugin: classify.pointnet, params: {points: 1000, align: pca, augment: {rotate: false}, epochs: 10}}
  - {id: recognition, plugin: evaluate.recognition}
  - {id: out,        plugin: io.results, params: {dir: out/primitives-pointnet}}
