stages:
  synthesize:
    cmd: python stages/synthesize.py --out data/raw/synth --metrics metrics/synth.json
    deps:
      - stages/synthesize.py
      - phygile/__init__.py
      - phygile/core/__init__.py
      - phygile/core/io.py
      - phygile/core/params.py
      - phygile/core/progress.py
      - phygile/core/rotations.py
      - phygile/data/__init__.py
      - phygile/data/motion.py
      - phygile/data/synth
      - phygile/robot/__init__.py
      - phygile/robot/floor.py
      - phygile/robot/g1.py
      - phygile/robot/kinematics.py
    params:
      - synthesize
      - robot
    outs:
      - data/raw/synth
    metrics:
      - metrics/synth.json:
          cache: false

  retarget:
    cmd: python stages/retarget.py --out data/processed/retarget --report data/processed/retarget_report.json --metrics metrics/retarget.json --table metrics/retarget.md
    deps:
      - stages/retarget.py
      - data/raw/bvh
      - phygile/retarget/maps
      - phygile/__init__.py
      - phygile/core/__init__.py
      - phygile/core/io.py
      - phygile/core/params.py
      - phygile/core/progress.py
      - phygile/core/rotations.py
      - phygile/data/__init__.py
      - phygile/data/errors.py
      - phygile/data/formats.py
      - phygile/data/motion.py
      - phygile/retarget/__init__.py
      - phygile/retarget/bvh.py
      - phygile/retarget/clip.py
      - phygile/retarget/human.py
      - phygile/retarget/joint_map.py
      - phygile/retarget/solver.py
      - phygile/retarget/stage.py
      - phygile/robot/__init__.py
      - phygile/robot/contact.py
      - phygile/robot/floor.py
      - phygile/robot/g1.py
      - phygile/robot/kinematics.py
    params:
      - retarget
      - robot
    outs:
      - data/processed/retarget
      - data/processed/retarget_report.json
      - metrics/retarget.md:
          cache: false
    metrics:
      - metrics/retarget.json:
          cache: false

  ingest:
    cmd: python stages/ingest.py --out data/processed/motions.parquet --report data/processed/ingest_report.json
    deps:
      - stages/ingest.py
      - data/raw/synth
      - data/raw/g1-moves
      - data/processed/retarget
      - phygile/__init__.py
      - phygile/core/__init__.py
      - phygile/core/io.py
      - phygile/core/params.py
      - phygile/core/progress.py
      - phygile/core/rotations.py
      - phygile/data/__init__.py
      - phygile/data/captions.py
      - phygile/data/errors.py
      - phygile/data/formats.py
      - phygile/data/ingest.py
      - phygile/data/motion.py
      - phygile/robot/__init__.py
      - phygile/robot/g1.py
      - phygile/robot/kinematics.py
    params:
      - ingest
      - features.fps
      - robot
    outs:
      - data/processed/motions.parquet
      - data/processed/ingest_report.json

  features:
    cmd: python stages/features.py --motions data/processed/motions.parquet --out data/processed/features --stats data/processed/feature_stats.json
    deps:
      - stages/features.py
      - data/processed/motions.parquet
      - phygile/__init__.py
      - phygile/core/__init__.py
      - phygile/core/io.py
      - phygile/core/params.py
      - phygile/core/progress.py
      - phygile/core/rotations.py
      - phygile/data/__init__.py
      - phygile/data/motion.py
      - phygile/features/__init__.py
      - phygile/features/dataset.py
      - phygile/features/extract.py
      - phygile/features/inverse.py
      - phygile/features/layout.py
      - phygile/features/stage.py
      - phygile/features/stats.py
      - phygile/robot/__init__.py
      - phygile/robot/g1.py
      - phygile/robot/kinematics.py
    params:
      - features
      - robot
    outs:
      - data/processed/features
      - data/processed/feature_stats.json

  label:
    cmd: python stages/label.py --motions data/processed/motions.parquet --manifest data/raw/synth/manifest.json --out data/processed/difficulty.parquet --metrics metrics/label.json
    deps:
      - stages/label.py
      - data/processed/motions.parquet
      - data/raw/synth
      - tests/data/human_captions.csv
      - tests/data/human_captions_dev_v3.csv
      - tests/data/human_captions_holdout.csv
      - tests/data/human_captions_holdout_v2.csv
      - phygile/__init__.py
      - phygile/core/__init__.py
      - phygile/core/io.py
      - phygile/core/params.py
      - phygile/core/text_encoder.py
      - phygile/data/__init__.py
      - phygile/data/motion.py
      - phygile/label
      - phygile/robot/__init__.py
      - phygile/robot/g1.py
    params:
      - label
    outs:
      - data/processed/difficulty.parquet
    metrics:
      - metrics/label.json:
          cache: false

  tags:
    cmd: python stages/tags.py --motions data/processed/motions.parquet --out data/processed/asfo.parquet --stats data/processed/tag_stats.json --plot metrics/tag_frequency.csv
    deps:
      - stages/tags.py
      - data/processed/motions.parquet
      - phygile/__init__.py
      - phygile/asfo/__init__.py
      - phygile/asfo/oversampling.py
      - phygile/asfo/stage.py
      - phygile/core/__init__.py
      - phygile/core/io.py
      - phygile/core/params.py
      - phygile/core/text_encoder.py
      - phygile/data/__init__.py
      - phygile/data/motion.py
      - phygile/label/__init__.py
      - phygile/label/backends.py
      - phygile/label/config.py
      - phygile/label/exemplars.py
      - phygile/label/lexicon.py
      - phygile/label/llm.py
      - phygile/label/offline.py
      - phygile/label/prompts
      - phygile/label/schema.py
      - phygile/label/taxonomy.py
      - phygile/robot/__init__.py
      - phygile/robot/g1.py
    params:
      - tags
    outs:
      - data/processed/asfo.parquet
      - data/processed/tag_stats.json
      - metrics/tag_frequency.csv:
          cache: false

  train_diffusion:
    foreach: [ours]   # the paper's "Ours"; "Ours w/o TP-MoE" (same budget) is in stages/ablation/dvc.yaml
    do:
      cmd: python stages/train_diffusion.py --variant ${item} --data data/processed --out models/gen/${item} --live metrics/train_diffusion/${item} --summary metrics/train_diffusion_${item}.json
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
        - models/gen/${item}:
            persist: true     # keeps ckpt.pt so a killed run resumes (a checkpoint from other params is ignored)
      metrics:
        - metrics/train_diffusion_${item}.json:
            cache: false
        - metrics/train_diffusion/${item}/metrics.json:
            cache: false
            persist: true
      plots:
        - metrics/train_diffusion/${item}/plots/metrics:
            cache: false
            persist: true     # a resumed run appends to its curves
            x: step

  train_evaluator:
    cmd: python stages/train_evaluator.py --motions data/processed/motions.parquet --features data/processed/features --out models/evaluator --metrics metrics/evaluator.json --live metrics/train_evaluator
    deps:
      - stages/train_evaluator.py
      - data/processed/motions.parquet
      - data/processed/features
      - phygile/__init__.py
      - phygile/core/__init__.py
      - phygile/core/checkpoint.py
      - phygile/core/io.py
      - phygile/core/params.py
      - phygile/core/progress.py
      - phygile/core/rotations.py
      - phygile/core/text_encoder.py
      - phygile/data/__init__.py
      - phygile/data/motion.py
      - phygile/eval/__init__.py
      - phygile/eval/evaluator.py
      - phygile/eval/metrics.py
      - phygile/eval/representation.py
      - phygile/eval/train_evaluator.py
      - phygile/features/__init__.py
      - phygile/features/dataset.py
      - phygile/features/extract.py
      - phygile/features/inverse.py
      - phygile/features/layout.py
      - phygile/robot/__init__.py
      - phygile/robot/floor.py
      - phygile/robot/g1.py
      - phygile/robot/kinematics.py
    params:
      - evaluator
    outs:
      - models/evaluator:
          persist: true
    metrics:
      - metrics/evaluator.json:
          cache: false
      - metrics/train_evaluator/metrics.json:
          cache: false
    plots:
      - metrics/train_evaluator/plots/metrics:
          cache: false
          x: step

  eval_generation:
    cmd: python stages/eval_generation.py --evaluator models/evaluator/evaluator.pt --model ours=models/gen/ours --features data/processed/features --motions data/processed/motions.parquet --metrics metrics/generation.json --table metrics/generation.md
    deps:
      - stages/eval_generation.py
      - models/evaluator
      - models/gen/ours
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
      - metrics/generation.json:
          cache: false
    outs:
      - metrics/generation.md:
          cache: false

  train_gmt:
    cmd: python stages/train_gmt.py --motions data/processed/motions.parquet --difficulty data/processed/difficulty.parquet --features data/processed/features --out models/gmt --live metrics/train_gmt --metrics metrics/train_gmt.json
    deps:
      - stages/train_gmt.py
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
      - gmt
      - domain_rand
      - train_gmt
      - robot
    outs:
      - models/gmt/checkpoints:
          persist: true     # rsl-rl checkpoints: a killed run resumes (checkpoints of other params are dropped)
      - models/gmt/policy.pt
    metrics:
      - metrics/train_gmt.json:
          cache: false
      - metrics/train_gmt/metrics.json:
          cache: false
          persist: true
    plots:
      - metrics/train_gmt/plots/metrics:
          cache: false
          persist: true
          x: step

  eval_tracking:
    cmd: python stages/eval_tracking.py --policy models/gmt/policy.pt --motions data/processed/motions.parquet --difficulty data/processed/difficulty.parquet --features data/processed/features --rollouts rollouts --metrics metrics/tracking.json --clips metrics/tracking_clips.json --table metrics/tracking.md
    deps:
      - stages/eval_tracking.py
      - models/gmt/policy.pt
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
    params:
      - gmt
      - domain_rand
      - eval_tracking
      - robot
    outs:
      - rollouts
      - metrics/tracking_clips.json:
          cache: false
      - metrics/tracking.md:
          cache: false
    metrics:
      - metrics/tracking.json:
          cache: false

  finetune_gmt:
    cmd: python stages/finetune_gmt.py --gmt models/gmt --generator models/gen/ours --motions data/processed/motions.parquet --difficulty data/processed/difficulty.parquet --features data/processed/features --out models/gmt_ft --live metrics/finetune_gmt --metrics metrics/finetune_gmt.json
    deps:
      - stages/finetune_gmt.py
      - models/gmt/checkpoints
      - models/gen/ours
      - data/processed/motions.parquet
      - data/processed/difficulty.parquet
      - data/processed/features/clips.parquet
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
      - phygile/core/rotations_torch.py
      - phygile/core/text_encoder.py
      - phygile/data/__init__.py
      - phygile/data/captions.py
      - phygile/data/errors.py
      - phygile/data/formats.py
      - phygile/data/ingest.py
      - phygile/data/mirror.py
      - phygile/data/motion.py
      - phygile/features/__init__.py
      - phygile/features/dataset.py
      - phygile/features/extract.py
      - phygile/features/inverse.py
      - phygile/features/layout.py
      - phygile/features/mirror.py
      - phygile/features/stats.py
      - phygile/finetune/__init__.py
      - phygile/finetune/execute.py
      - phygile/finetune/horizon.py
      - phygile/finetune/tracker.py
      - phygile/gen
      - phygile/gmt/__init__.py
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
      - finetune_gmt
      - perform
      - train_gmt
      - gmt
      - domain_rand
      - robot
    outs:
      - models/gmt_ft/checkpoints:
          persist: true     # round checkpoints: a killed run resumes after its last round
      - models/gmt_ft/policy.pt
    metrics:
      - metrics/finetune_gmt.json:
          cache: false
      - metrics/finetune_gmt/metrics.json:
          cache: false
          persist: true
    plots:
      - metrics/finetune_gmt/plots/metrics:
          cache: false
          persist: true
          x: step

  finetune_gen:
    cmd: python stages/finetune_gen.py --generator models/gen/ours --policy models/gmt_ft/policy.pt --motions data/processed/motions.parquet --difficulty data/processed/difficulty.parquet --asfo data/processed/asfo.parquet --features data/processed/features --out models/gen/ours_ft --live metrics/finetune_gen --metrics metrics/finetune_gen.json
    deps:
      - stages/finetune_gen.py
      - models/gen/ours
      - models/gmt_ft/policy.pt
      - data/processed/motions.parquet
      - data/processed/difficulty.parquet
      - data/processed/asfo.parquet
      - data/processed/features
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
      - phygile/core/rotations_torch.py
      - phygile/core/text_encoder.py
      - phygile/data/__init__.py
      - phygile/data/captions.py
      - phygile/data/errors.py
      - phygile/data/formats.py
      - phygile/data/ingest.py
      - phygile/data/mirror.py
      - phygile/data/motion.py
      - phygile/features/__init__.py
      - phygile/features/dataset.py
      - phygile/features/extract.py
      - phygile/features/inverse.py
      - phygile/features/layout.py
      - phygile/features/mirror.py
      - phygile/features/stats.py
      - phygile/finetune/__init__.py
      - phygile/finetune/execute.py
      - phygile/finetune/generator.py
      - phygile/finetune/horizon.py
      - phygile/finetune/tracker.py
      - phygile/gen
      - phygile/gmt/__init__.py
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
      - finetune_gen
      - perform
      - features
      - gmt
      - robot
    outs:
      - models/gen/ours_ft:
          persist: true     # keeps ckpt.pt so a killed run resumes (a checkpoint of other settings is ignored)
    metrics:
      - metrics/finetune_gen.json:
          cache: false
      - metrics/finetune_gen/metrics.json:
          cache: false
          persist: true
    plots:
      - metrics/finetune_gen/plots/metrics:
          cache: false
          persist: true
          x: step

  evaluate:
    cmd: python stages/evaluate.py --evaluator models/evaluator/evaluator.pt --generator models/gen/ours --policy models/gmt/policy.pt --finetuned models/gmt_ft/policy.pt --finetuned-generator models/gen/ours_ft --features data/processed/features --motions data/processed/motions.parquet --difficulty data/processed/difficulty.parquet --tracking metrics/tracking.md --rollouts rollouts_perform --metrics metrics/report.json --report metrics/report.md --plots metrics/report
    deps:
      - stages/evaluate.py
      - models/evaluator/evaluator.pt
      - models/gen/ours
      - models/gmt/policy.pt
      - models/gmt_ft/policy.pt
      - models/gen/ours_ft
      - data/processed/features
      - data/processed/motions.parquet
      - data/processed/difficulty.parquet
      - metrics/tracking.md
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
      - phygile/core/rotations_torch.py
      - phygile/core/stats.py
      - phygile/core/text_encoder.py
      - phygile/data/__init__.py
      - phygile/data/captions.py
      - phygile/data/errors.py
      - phygile/data/formats.py
      - phygile/data/ingest.py
      - phygile/data/mirror.py
      - phygile/data/motion.py
      - phygile/eval/__init__.py
      - phygile/eval/checks.py
      - phygile/eval/evaluator.py
      - phygile/eval/execution.py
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
      - phygile/finetune/__init__.py
      - phygile/finetune/execute.py
      - phygile/finetune/horizon.py
      - phygile/finetune/rollout.py
      - phygile/gen
      - phygile/gmt/__init__.py
      - phygile/gmt/config.py
      - phygile/gmt/env.py
      - phygile/gmt/mcap_log.py
      - phygile/gmt/mdp
      - phygile/gmt/motion_lib.py
      - phygile/gmt/policy.py
      - phygile/robot/__init__.py
      - phygile/robot/contact.py
      - phygile/robot/dynamics.py
      - phygile/robot/floor.py
      - phygile/robot/g1.py
      - phygile/robot/kinematics.py
      - phygile/sim
    params:
      - evaluate
      - perform
      - gmt
      - robot
    outs:
      - rollouts_perform
      - metrics/report.md:
          cache: false
    metrics:
      - metrics/report.json:
          cache: false
    plots:
      - metrics/report/executed_per_level.csv:
          cache: false
          x: level
          y: executed
          template: bar_horizontal
      - metrics/report/physics.csv:
          cache: false
          x: method
          y: value
          template: bar_horizontal

  export_onnx:
    cmd: python stages/export_onnx.py --policy models/gmt/policy.pt --out models/gmt/policy.onnx --metrics metrics/export_onnx.json
    deps:
      - stages/export_onnx.py
      - models/gmt/policy.pt
      - phygile/__init__.py
      - phygile/core/__init__.py
      - phygile/core/checkpoint.py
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
      - phygile/data/motion.py
      - phygile/gmt/__init__.py
      - phygile/gmt/config.py
      - phygile/gmt/export.py
      - phygile/gmt/moe.py
      - phygile/gmt/motion_lib.py
      - phygile/gmt/policy.py
      - phygile/robot/__init__.py
      - phygile/robot/contact.py
      - phygile/robot/dynamics.py
      - phygile/robot/floor.py
      - phygile/robot/g1.py
      - phygile/robot/kinematics.py
      - phygile/sim/__init__.py
      - phygile/sim/mujoco_backend.py
      - phygile/sim/state.py
      - phygile/sim/warp_backend.py
    outs:
      - models/gmt/policy.onnx
    metrics:
      - metrics/export_onnx.json:
          cache: false

  previews:
    cmd: python stages/previews.py --model models/gen/ours --rollouts rollouts --clips metrics/tracking_clips.json --out metrics/previews
    deps:
      - stages/previews.py
      - models/gen/ours
      - rollouts
      - metrics/tracking_clips.json
      - phygile/__init__.py
      - phygile/asfo/__init__.py
      - phygile/asfo/mirror.py
      - phygile/core/__init__.py
      - phygile/core/checkpoint.py
      - phygile/core/distributed.py
      - phygile/core/gl.py
      - phygile/core/io.py
      - phygile/core/params.py
      - phygile/core/progress.py
      - phygile/core/rotations.py
      - phygile/core/rotations_torch.py
      - phygile/core/text_encoder.py
      - phygile/data/__init__.py
      - phygile/data/captions.py
      - phygile/data/errors.py
      - phygile/data/formats.py
      - phygile/data/ingest.py
      - phygile/data/mirror.py
      - phygile/data/motion.py
      - phygile/features/__init__.py
      - phygile/features/dataset.py
      - phygile/features/extract.py
      - phygile/features/inverse.py
      - phygile/features/layout.py
      - phygile/features/mirror.py
      - phygile/features/stats.py
      - phygile/gen
      - phygile/gmt/__init__.py
      - phygile/gmt/config.py
      - phygile/gmt/mcap_log.py
      - phygile/gmt/motion_lib.py
      - phygile/robot
      - phygile/sim/__init__.py
      - phygile/sim/mujoco_backend.py
      - phygile/sim/state.py
      - phygile/sim/warp_backend.py
      - phygile/viz/__init__.py
      - phygile/viz/previews.py
      - phygile/viz/rollout.py
      - phygile/viz/sheet.py
    params:
      - previews
      - robot
      - gmt
    outs:
      - metrics/previews:
          cache: false     # the contact sheets are committed (README, docs/previews.md)

plots:
  - tag_frequency:
      template: bar_horizontal
      x: tag
      y:
        metrics/tag_frequency.csv: [before, after]
      title: ASFO tag frequency before and after oversampling
  - train_gmt_curves:
      template: linear
      x: step
      y:
        metrics/train_gmt/plots/metrics/Train/mean_episode_length.tsv: mean_episode_length
        metrics/train_gmt/plots/metrics/Metrics/mpjpe.tsv: mpjpe
      title: GMT training (episode length in steps, MPJPE in m)
