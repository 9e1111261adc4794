# No forward selection by cross-validated rollout error.
defaults: [default, _self_]
enabled: false
