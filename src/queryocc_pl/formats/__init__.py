"""The files on disk, one layer below every stage that reads or writes them.

* :mod:`.occ3d`: Occ3D ``labels.npz`` ground truth and the RayIoU origin protocol's files;
* :mod:`.pixel_maps`: the fixed pixel order of the pseudo-label maps;
* :mod:`.pseudolabel_cache`: the pseudo-label cache (layout, manifest, checked entries), read by
  the datasets and written by the providers of :mod:`queryocc_pl.pseudolabels`;
* :mod:`.lidarseg_labels`: the nuScenes-lidarseg ``.bin`` label files.

The package re-exports nothing: import from the module that defines a name.
"""
