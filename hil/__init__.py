"""The harness: scenarios, launching and supervising runs, campaigns, judging, reports, the `avgs` command."""
