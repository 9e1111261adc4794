# The proximal solver of the sparse phase and its λ path (FitConfig.optimizer); the L1
# weight is chosen from the data. fista, pgd, pgd_ls: this file with another solver.
name: apgd
penalty: path            # path (λ grid + BIC on refits) | fixed
lam: null                # λ on the column-scaled problem when penalty=fixed
path_length: 10
lambda_floor: 1.0e-4
max_iter: 5000
tol: 1.0e-6
polish: true             # end each lasso solve with the exact active-set minimiser
