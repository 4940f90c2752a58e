"""The living fleet study: policies x strategies x seeds, and its report."""
