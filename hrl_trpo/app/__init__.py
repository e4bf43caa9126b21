"""The application: the command line, its errors, and one run from a config to its log."""
