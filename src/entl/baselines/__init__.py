"""Behaviour-cloning baselines on ENTL's data (DESIGN §8): ``il-lstm`` and ``decision-transformer``.

    models.BaselineConfig(kind, vocab_size, image_tokens, num_categories), models.build_model(cfg)
    train.BaselineTrainConfig(kind, data, out, tokenizer=...), train.train(cfg) -> last metrics
    agent.load_baseline(RUN, task) -> harness agent        (``entl eval --agent RUN``)
    cli                                                     (``entl baseline train``)

They train on the same windows, HST labels, schedule and seeds as ``entl train``; a run
directory holds ``config.json`` with ``"kind"``, ``metrics.jsonl`` and ``last.pt``.
Nothing is imported here: ``entl --help`` loads ``entl.baselines.cli`` and must stay fast.
"""
