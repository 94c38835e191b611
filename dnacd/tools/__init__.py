"""What only runs on the ground or on the bench: demo, eval, bench, fuzz, soak."""
