"""Baselines (DESIGN §8): behaviour cloning on ENTL's data (``il-lstm``, ``decision-transformer``)
and reinforcement learning in the simulator (``ppo``, the DD-PPO role).

    models.BaselineConfig(kind, vocab_size, image_tokens, num_categories), models.build_model(cfg)
    train.BaselineTrainConfig(kind, data, out, tokenizer=...), train.train(cfg) -> last metrics
    ppo_env.GeodesicReward, ppo_env.PolicyObservation, ppo_env.make_vec_env   (PPO's envs)
    ppo.PPOTrainConfig(out, task=..., frames=...), ppo.train(cfg) -> last metrics
    agent.load_baseline(RUN, task) -> harness agent        (``entl eval --agent RUN``, any kind)
    cli                                                     (``entl baseline train``)

The BC kinds train on the same windows, HST labels, schedule and seeds as ``entl train``; a run
directory holds ``config.json`` with ``"kind"``, ``metrics.jsonl`` and ``last.pt`` (``ppo``:
``last.zip``, an SB3 model). Nothing is imported here: ``entl --help`` loads
``entl.baselines.cli`` and must stay fast.
"""
