"""Task-level Lego suites: simulated failures, a classical and a VLM recoverer."""
