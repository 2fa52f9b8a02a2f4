"""Shared test setup: a persistent XLA compilation cache for the session, so tests that build identical
programs (e.g. a run and its resumed twin) compile once. MJX programs take tens of seconds to compile on CPU."""

import os
import tempfile

import jax

_cache = os.environ.get("JSNN_TEST_COMPILATION_CACHE") or os.path.join(tempfile.gettempdir(), "jsnn-test-xla-cache")
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
