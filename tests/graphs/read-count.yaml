# Reads the shared sample scenes (one sub-folder per stacking condition) and counts them.
flow: 1
name: read-count
source:
  plugin: io.read
  params: {path: ../../../shared/data/sample/binpick, truth_dir: ../../../shared/data/sample/binpick_gt}
nodes:
  - {id: finite, plugin: filter.finite}
  - {id: count, plugin: test.count, in: source}
