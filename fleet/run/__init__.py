"""One run from start to results.json: its context, lifecycle, folder, results and watchdog."""
