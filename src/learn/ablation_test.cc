// Ablation suite tests (being written).
