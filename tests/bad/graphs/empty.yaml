# Nothing but this comment.
# expect: {file}:3:1: a graph file is a map with `name`, `source` and `nodes`, not null
