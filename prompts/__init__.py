"""The prompt templates, one ``<Task>.toml`` each; installed as the package ``ihac_cli.prompts``
(see pyproject.toml) and read by ``ihac_cli.llm.prompts`` through importlib.resources."""
