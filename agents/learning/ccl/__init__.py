"""CCL learning core: MIA query strategies, wire packing, distillation stage, experiments."""
