# The tracker ablation (paper, Table "Quantitative evaluation on General Motion Tracking"): GMT (MLP) / PhyGile-C /
# -CF / -CFM / PhyGile, two stages per variant of params.yaml's ablate_gmt, each train_gmt at the same budget, then
# one table: ablate_gmt_stage_one@<v> trains up to where Stage II begins (Stage I: the level curriculum; the whole
# run without Stage II), ablate_gmt@<v> resumes from its last checkpoint (Stage II) and evaluates. Not part of
# `make pipeline` (five trackers: 70 min to 2.5 h on 2 cores): `make ablation`, or `dvc repro stages/ablation/dvc.yaml`.
# Stages run in the project root (wdir) and read its params.yaml.
vars:
  - ../../params.yaml:ablate_gmt

stages:
  ablate_gmt_stage_one:
    foreach: ${ablate_gmt.variants}
    do:
      wdir: ../..
      cmd: python stages/ablate_gmt_stage_one.py --variant ${key} --motions data/processed/motions.parquet --difficulty data/processed/difficulty.parquet --features data/processed/features --out models/ablation/${key}/stage_one
      deps:
        - stages/ablate_gmt_stage_one.py
        - data/processed/motions.parquet
        - data/processed/difficulty.parquet
        - data/processed/features/clips.parquet
        - phygile/__init__.py
        - phygile/core/__init__.py
        - phygile/core/checkpoint.py
        - phygile/core/distributed.py
        - phygile/core/io.py
        - phygile/core/params.py
        - phygile/core/progress.py
        - phygile/core/rotations.py
        - phygile/core/rotations_torch.py
        - phygile/data/__init__.py
        - phygile/data/captions.py
        - phygile/data/errors.py
        - phygile/data/formats.py
        - phygile/data/ingest.py
        - phygile/data/mirror.py
        - phygile/data/motion.py
        - phygile/gmt/__init__.py
        - phygile/gmt/ablation.py
        - phygile/gmt/adaptive.py
        - phygile/gmt/config.py
        - phygile/gmt/curriculum.py
        - phygile/gmt/env.py
        - phygile/gmt/expansion.py
        - phygile/gmt/mdp
        - phygile/gmt/moe.py
        - phygile/gmt/motion_lib.py
        - phygile/gmt/policy.py
        - phygile/gmt/train.py
        - phygile/robot/__init__.py
        - phygile/robot/g1.py
        - phygile/robot/kinematics.py
        - phygile/sim
      params:
        - ablate_gmt.iterations
        - ablate_gmt.variants.${key}
        - train_gmt
        - gmt
        - domain_rand
        - robot
      outs:
        - models/ablation/${key}/stage_one:
            persist: true   # checkpoints: a killed Stage I resumes; those made before Stage II serve new Stage II settings

  ablate_gmt:
    foreach: ${ablate_gmt.variants}
    do:
      wdir: ../..
      cmd: python stages/ablate_gmt.py --variant ${key} --motions data/processed/motions.parquet --difficulty data/processed/difficulty.parquet --features data/processed/features --stage-one models/ablation/${key}/stage_one --out models/ablation/${key} --live metrics/ablation/${key} --metrics metrics/ablation/${key}.json --routing metrics/ablation/${key}_routing.png
      deps:
        - stages/ablate_gmt.py
        - models/ablation/${key}/stage_one
        - data/processed/motions.parquet
        - data/processed/difficulty.parquet
        - data/processed/features/clips.parquet
        - phygile/__init__.py
        - phygile/core/__init__.py
        - phygile/core/checkpoint.py
        - phygile/core/distributed.py
        - phygile/core/io.py
        - phygile/core/params.py
        - phygile/core/progress.py
        - phygile/core/rotations.py
        - phygile/core/rotations_torch.py
        - phygile/data/__init__.py
        - phygile/data/captions.py
        - phygile/data/errors.py
        - phygile/data/formats.py
        - phygile/data/ingest.py
        - phygile/data/mirror.py
        - phygile/data/motion.py
        - phygile/gmt/__init__.py
        - phygile/gmt/ablation.py
        - phygile/gmt/adaptive.py
        - phygile/gmt/config.py
        - phygile/gmt/curriculum.py
        - phygile/gmt/env.py
        - phygile/gmt/evaluate.py
        - phygile/gmt/expansion.py
        - phygile/gmt/mcap_log.py
        - phygile/gmt/mdp
        - phygile/gmt/moe.py
        - phygile/gmt/motion_lib.py
        - phygile/gmt/policy.py
        - phygile/gmt/train.py
        - phygile/robot/__init__.py
        - phygile/robot/g1.py
        - phygile/robot/kinematics.py
        - phygile/sim
        - phygile/viz/__init__.py
        - phygile/viz/routing.py
        - phygile/viz/sheet.py
      params:
        - ablate_gmt.split
        - ablate_gmt.iterations
        - ablate_gmt.variants.${key}
        - train_gmt
        - gmt
        - domain_rand
        - eval_tracking
        - robot
      outs:
        - models/ablation/${key}/checkpoints:
            persist: true   # a killed variant resumes from its last checkpoint
        - models/ablation/${key}/policy.pt
      metrics:
        - metrics/ablation/${key}.json:
            cache: false
      plots:
        - metrics/ablation/${key}/plots/metrics:   # training curves, with Routing/expert_<j> shares of a MoE
            cache: false
            persist: true
            x: step
        - metrics/ablation/${key}_routing.png:      # per-level expert utilization (phygile/viz/routing.py)
            cache: false

  ablation_table:
    wdir: ../..
    cmd: python stages/ablation_table.py --results metrics/ablation --table metrics/tracking_ablation.md --metrics metrics/tracking_ablation.json
    deps:
      - stages/ablation_table.py
      - metrics/ablation
      - phygile/__init__.py
      - phygile/core/__init__.py
      - phygile/core/checkpoint.py
      - phygile/core/distributed.py
      - phygile/core/io.py
      - phygile/core/params.py
      - phygile/core/progress.py
      - phygile/core/rotations.py
      - phygile/core/rotations_torch.py
      - phygile/data/__init__.py
      - phygile/data/captions.py
      - phygile/data/errors.py
      - phygile/data/formats.py
      - phygile/data/ingest.py
      - phygile/data/mirror.py
      - phygile/data/motion.py
      - phygile/gmt/__init__.py
      - phygile/gmt/ablation.py
      - phygile/gmt/adaptive.py
      - phygile/gmt/config.py
      - phygile/gmt/curriculum.py
      - phygile/gmt/env.py
      - phygile/gmt/expansion.py
      - phygile/gmt/mdp
      - phygile/gmt/moe.py
      - phygile/gmt/motion_lib.py
      - phygile/gmt/policy.py
      - phygile/gmt/train.py
      - phygile/robot/__init__.py
      - phygile/robot/g1.py
      - phygile/robot/kinematics.py
      - phygile/sim
    params:
      - ablate_gmt
    outs:
      - metrics/tracking_ablation.md:
          cache: false
    metrics:
      - metrics/tracking_ablation.json:
          cache: false
