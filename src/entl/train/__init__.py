"""ENTL training (DESIGN §6): HST relabelling, training windows, the trainer, its benchmark.

    hst.hindsight_relabel(visible, pose_tokens, action, rng) -> (goal, action_label)
    data.WindowDataset(tokens, arrays, starts, ends, window=T)   or  .from_dir(DIR, tokens)
    trainer.TrainConfig(...), trainer.train(cfg, resume=False, tokens=None) -> last metrics
    bench.run(args)                                  (``entl bench train``)

A run directory holds ``config.json`` (resolved settings), ``metrics.jsonl`` (one JSON object
per logged step: ``split`` train/val, total ``loss`` and per-head ``pose``/``action``/``frame``),
TensorBoard events in ``tb/``, ``last.pt`` and periodic ``ckpt-STEP.pt``.
"""
