"""Evaluation of a validation or test epoch, one module each (import from the module that
defines a name):

* :mod:`~queryocc_pl.evaluation.stage_evaluator`: ``StageEvaluator``, one per stage: the metric
  collection (``OccupancyIoU``, ``RayIoU``, the threshold sweep, lidar segmentation, the loss),
  the tally of evaluated and unreadable samples, and the report (logged, printed, written);
* :mod:`~queryocc_pl.evaluation.tally`: ``EvalTally`` and ``gather_tallies``, the per-rank
  counts of val, test and predict and their sum over ranks;
* :mod:`~queryocc_pl.evaluation.prediction`: ``OccupancyPrediction``, what ``predict_step``
  returns to the prediction writer;
* :mod:`~queryocc_pl.evaluation.run_dir`: ``run_report_dir``, the run's own folder (the
  ``WandbLogger`` case) for ``test_metrics.json`` and the run's ``config.yaml``.

The package imports none of them itself: torchmetrics takes seconds to import, which a caller
that only needs the run folder should not pay.
"""
