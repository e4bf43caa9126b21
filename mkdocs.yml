site_name: hrl_trpo
docs_dir: docs
theme: readthedocs
nav:
  - Home: index.md
  - User guide:
      - Configuration: configuration.md
      - Algorithms: algorithms.md
      - Seeds, sweeps and search: sweeps.md
      - Logs, resume and status: logs.md
      - When things go wrong: troubleshooting.md
  - The thesis:
      - Reproducing the thesis: reproduction.md
      - Claims at full scale: claims_full.md
      - Claims at two dispatch levels: claims_levels.md
      - How claims are decided: statistics.md
      - Readings: readings.md
      - Thesis specification: thesis_spec.md
  - Development:
      - Benchmarks: benchmarks.md
      - Testing: testing.md
      - Mutation testing: mutation.md
      - Architecture: architecture.md
      - Extending: extending.md
