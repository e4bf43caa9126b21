# Fig. 4.2's control arm: Alg. 4 exactly as algo=hier_wgppi (per-step options, per-option
# buffers, the same updates) but with plain TRPO steps: a gradient memory of 1 leaves WGPPI's
# weighting only the current gradient. Against it, the comparison isolates what WGPPI does.
defaults:
  - hier_wgppi_schema

memory: 1
