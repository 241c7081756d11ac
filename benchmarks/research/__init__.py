"""
One-off research probes, not part of the user-facing benchmarks: each answered one question (why a setting wins or
loses, where the time goes, whether something grows or depends on the thread count), and the results pages
(``benchmarks/results/``) record what it measured and name its command. They are kept so that those measurements can
be rerun: ``python -m benchmarks.research.<name>``.
"""
