# Proximal solver for the sparse phase; the L1 weight is chosen from the data.
name: pgd_ls
penalty: path            # path (λ grid + BIC on refits) | scaled_lasso | fixed
lam: null                # λ on the column-scaled problem when penalty=fixed
path_length: 16
lambda_floor: 1.0e-4
support_threshold: 1.0e-3
refit_ridge: 0.0
max_iter: 5000
tol: 1.0e-8
hygiene: true
