"""The CCL science plan, its reports and figures, and the studies of the CCL method."""
