"""The LLM gateway: prompt templates, answer parsing, backends, the prompt cache, the ledger."""
