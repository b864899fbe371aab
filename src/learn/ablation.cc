// Ablation suites (being written).
