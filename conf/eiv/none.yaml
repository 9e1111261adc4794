# No errors-in-variables correction.
defaults: [default, _self_]
draws: 0
