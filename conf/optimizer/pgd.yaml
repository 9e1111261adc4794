# apgd.yaml with the pgd solver (lsindy_torch/optim)
defaults: [apgd, _self_]
name: pgd
