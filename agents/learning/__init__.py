"""Learning code (MLP, distillation, query strategies, analytic statistics); imports neither zenoh nor the fleet."""
