site_name: hrl_trpo
docs_dir: docs
theme: readthedocs
# links to the repository's files outside docs/ become their paths on the site
hooks:
  - tools/mkdocs_hooks.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
nav:
  - Home: index.md
  - User guide:
      - Configuration: configuration.md
      - Algorithms: algorithms.md
      - Seeds, sweeps and search: sweeps.md
      - Logs, resume and status: logs.md
      - Python API: api.md
      - When things go wrong: troubleshooting.md
  - The thesis:
      - Reproducing the thesis: reproduction.md
      - Claims at full scale: claims_full.md
      - Claims at two dispatch levels: claims_levels.md
      - How claims are decided: statistics.md
      - Readings: readings.md
      - A search's report: search_tune_wgppi/search.md
      - Thesis specification: thesis_spec.md
  - Development:
      - Benchmarks: benchmarks.md
      - Testing: testing.md
      - Mutation testing: mutation.md
      - Architecture: architecture.md
      - Extending: extending.md
