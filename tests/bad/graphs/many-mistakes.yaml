# Seven mistakes in one file: the checker reports every one, in file order.
# errors: 7
# expect: {file}:10:21: node `a`: field `plugin`: unknown plugin `test.pas`
# expect: 7 errors found
flow: 1
name: broken
seed: 1
source: {plugin: test.frames, params: {frames: 3}}
nodes:
  - {id: a, plugin: test.pas}                                   # unknown plugin
  - {id: b, plugin: test.jitter, params: {amount: 0.1}}         # unknown (and so missing) parameter
  - {id: c, plugin: test.jitter, params: {amount_m: 5}}         # out of range
  - {id: d, plugin: test.split, in: nowhere}                    # unknown node in `in`
  - {id: e, plugin: test.pass, in: d.objects}                   # type mismatch
  - {id: d, plugin: test.count, in: c}                          # duplicate id
