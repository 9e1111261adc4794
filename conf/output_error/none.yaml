# No output-error refinement, and none of its tests (the plain regression fit).
defaults: [default, _self_]
enabled: false
swaps: false
add: false
add_lagrangian: false
prune: false
