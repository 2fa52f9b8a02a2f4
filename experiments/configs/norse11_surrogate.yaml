# Norse 1.1's SuperSpike (use with --config, on an FS-DDPG preset): Norse 1.1 stores LIFParameters' alpha and never
# uses it, so the study's `method="super", alpha=100` computes SPEC's E6 with beta = 1 on such a Norse
# (tests/test_norse_parity.py; RESULTS.md, "Norse 1.1's surrogate"). SPEC's beta = 100 stays the presets' default.
surrogate_beta: 1.0
