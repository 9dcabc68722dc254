# The ablations. Tracker (paper, Table "Quantitative evaluation on General Motion Tracking"): GMT (MLP) / PhyGile-C /
# -CF / -CFM / PhyGile, two stages per variant of params.yaml's ablate_gmt, each train_gmt at the same budget, then
# one table: ablate_gmt_stage_one@<v> trains up to where Stage II begins (Stage I: the level curriculum; the whole
# run without Stage II), ablate_gmt@<v> resumes from its last checkpoint (Stage II) and evaluates. Not part of
# `make pipeline` (five trackers: 70 min to 2.5 h on 2 cores). Generator: "Ours w/o TP-MoE" (about 7 min to train,
# 5 to evaluate; the last two stages). `make ablation`, or `dvc repro stages/ablation/dvc.yaml`.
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
        - phygile/core/stats.py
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
        - phygile/gmt/resume.py
        - phygile/gmt/train.py
        - phygile/robot/__init__.py
        - phygile/robot/contact.py
        - phygile/robot/dynamics.py
        - phygile/robot/floor.py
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
        - phygile/core/stats.py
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
        - phygile/gmt/resume.py
        - phygile/gmt/train.py
        - phygile/robot/__init__.py
        - phygile/robot/contact.py
        - phygile/robot/dynamics.py
        - phygile/robot/floor.py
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
      - phygile/core/stats.py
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
      - phygile/gmt/resume.py
      - phygile/gmt/train.py
      - phygile/robot/__init__.py
      - phygile/robot/contact.py
      - phygile/robot/dynamics.py
      - phygile/robot/floor.py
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

  # The generator ablation (paper, generation table "Ours w/o TP-MoE"): the same budget without TP-MoE, then the
  # generation table of both models (metrics/generation_ablation.md). Out of `make pipeline` for its 60 min budget.
  train_diffusion_no_tpmoe:
    wdir: ../..
    cmd: python stages/train_diffusion.py --variant no_tpmoe --data data/processed --out models/gen/no_tpmoe --live metrics/train_diffusion/no_tpmoe --summary metrics/train_diffusion_no_tpmoe.json
    deps:
      - stages/train_diffusion.py
      - data/processed/features
      - data/processed/feature_stats.json
      - data/processed/motions.parquet
      - data/processed/asfo.parquet
      - data/processed/difficulty.parquet
      - phygile/__init__.py
      - phygile/asfo/__init__.py
      - phygile/asfo/mirror.py
      - phygile/core/__init__.py
      - phygile/core/checkpoint.py
      - phygile/core/distributed.py
      - phygile/core/io.py
      - phygile/core/params.py
      - phygile/core/progress.py
      - phygile/core/rotations.py
      - phygile/core/text_encoder.py
      - phygile/data/__init__.py
      - phygile/data/mirror.py
      - phygile/data/motion.py
      - phygile/features/__init__.py
      - phygile/features/dataset.py
      - phygile/features/extract.py
      - phygile/features/inverse.py
      - phygile/features/layout.py
      - phygile/features/mirror.py
      - phygile/features/stats.py
      - phygile/gen/__init__.py
      - phygile/gen/config.py
      - phygile/gen/data.py
      - phygile/gen/denoiser.py
      - phygile/gen/dropout.py
      - phygile/gen/sampler.py
      - phygile/gen/schedule.py
      - phygile/gen/sides.py
      - phygile/gen/text.py
      - phygile/gen/tpmoe.py
      - phygile/gen/train.py
      - phygile/robot/__init__.py
      - phygile/robot/g1.py
      - phygile/robot/kinematics.py
    params:
      - train_diffusion
    outs:
      - models/gen/no_tpmoe:
          persist: true     # keeps ckpt.pt so a killed run resumes (a checkpoint from other params is ignored)
    metrics:
      - metrics/train_diffusion_no_tpmoe.json:
          cache: false
      - metrics/train_diffusion/no_tpmoe/metrics.json:
          cache: false
          persist: true
    plots:
      - metrics/train_diffusion/no_tpmoe/plots/metrics:
          cache: false
          persist: true     # a resumed run appends to its curves
          x: step

  eval_generation_ablation:
    wdir: ../..
    cmd: python stages/eval_generation.py --evaluator models/evaluator/evaluator.pt --model ours=models/gen/ours --model no_tpmoe=models/gen/no_tpmoe --features data/processed/features --motions data/processed/motions.parquet --metrics metrics/generation_ablation.json --table metrics/generation_ablation.md
    deps:
      - stages/eval_generation.py
      - models/evaluator
      - models/gen/ours
      - models/gen/no_tpmoe
      - data/processed/features
      - data/processed/motions.parquet
      - phygile/__init__.py
      - phygile/asfo/__init__.py
      - phygile/asfo/mirror.py
      - phygile/core/__init__.py
      - phygile/core/checkpoint.py
      - phygile/core/distributed.py
      - phygile/core/io.py
      - phygile/core/params.py
      - phygile/core/progress.py
      - phygile/core/rotations.py
      - phygile/core/text_encoder.py
      - phygile/data/__init__.py
      - phygile/data/mirror.py
      - phygile/data/motion.py
      - phygile/eval/__init__.py
      - phygile/eval/checks.py
      - phygile/eval/evaluator.py
      - phygile/eval/generation.py
      - phygile/eval/metrics.py
      - phygile/eval/representation.py
      - phygile/features/__init__.py
      - phygile/features/dataset.py
      - phygile/features/extract.py
      - phygile/features/inverse.py
      - phygile/features/layout.py
      - phygile/features/mirror.py
      - phygile/features/stats.py
      - phygile/gen
      - phygile/robot/__init__.py
      - phygile/robot/contact.py
      - phygile/robot/floor.py
      - phygile/robot/g1.py
      - phygile/robot/kinematics.py
    params:
      - eval_generation
      - robot
    metrics:
      - metrics/generation_ablation.json:
          cache: false
    outs:
      - metrics/generation_ablation.md:
          cache: false
