"""Site projects: a folder with a ``site.toml``, run stage by stage with content-hash caching
(:mod:`~trailblazer.site.pipeline`), its config and state files, and the embedded demo site."""
