"""Deployment: the trained network as ONNX graphs, their parity with PyTorch, a torch-free runtime.

* :mod:`~queryocc_pl.deploy.graphs`: the ``nn.Module`` wrappers of plain tensors that are
  exported (scene encoder, query decoder, Occ3D voxel grid);
* :mod:`~queryocc_pl.deploy.export`: ``torch.onnx.export`` of them and the JSON sidecar;
* :mod:`~queryocc_pl.deploy.sidecar`: the sidecar's schema (plain Python: no torch);
* :mod:`~queryocc_pl.deploy.runtime`: onnxruntime + NumPy only (no torch, directly or through
  the package): the graphs run on a nuScenes-format dataroot, ``<token>.npz`` written;
* :mod:`~queryocc_pl.deploy.parity`: the graphs beside PyTorch on the validation set.

This ``__init__`` imports nothing, so that importing the runtime never pulls in torch.
"""
