# Parameters of the regrasp model server (paper 000), docs/nodes.md. Every parameter is declared
# by the node with a description; these are its request limits and how it computes a predict.
# `.venv/bin/regrasp_model_server --ros-args --params-file config/regrasp_model_server.yaml`

regrasp_model_server:
  ros__parameters:
    bag_root: bags
    model_path: bags/models/regrasp
    max_batch: 100000             # rows of one predict
    max_grid_size: 64             # density-grid points per axis
    max_samples: 10000            # samples of s' per row
    max_grid_cells: 2097152       # rows x grid_size^3 of one predict (8 bytes each in the answer)
    max_sample_draws: 1000000     # rows x n_samples of one predict
    inline_rows: 8                # up to this many rows, no grid or samples: in the callback
    rows_per_step: 256            # rows computed at once in the worker (rows x trials x 8 bytes)
    ray_address: ""               # fit's CV sums: "" in process, local, or a Ray cluster address
