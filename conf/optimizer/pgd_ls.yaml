# apgd.yaml with the pgd_ls solver (lsindy_torch/optim)
defaults: [apgd, _self_]
name: pgd_ls
