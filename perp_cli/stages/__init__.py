"""The pipeline's stages. Each ``run(run, ...) -> Artifact`` finds its inputs in the store,
builds (or reuses) its artifact and returns it. Stages call the library; never the CLI."""
