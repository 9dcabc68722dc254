"""Physics-prefix-guided generation and fine-tuning (paper, Methods "Physics-Prefix-Guided Motion Generation
Fine-tuning"): execution of generated motion by the GMT (:mod:`.execute`), the receding-horizon
generate–simulate–select loop (:mod:`.horizon`) and PPO fine-tuning of the tracker on its rollouts
(:mod:`.tracker`)."""
