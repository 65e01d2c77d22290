"""Running episodes, aggregating them into the paper's tables, and reporting."""
