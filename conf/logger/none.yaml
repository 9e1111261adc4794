# No TensorBoard logging.
name: none
