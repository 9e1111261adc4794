# apgd.yaml with the fista solver (lsindy_torch/optim)
defaults: [apgd, _self_]
name: fista
