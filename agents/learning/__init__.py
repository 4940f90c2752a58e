"""Learning code (MLP, distillation, query strategies, analytic statistics); no zenoh, no fleet."""
