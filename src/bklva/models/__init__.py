"""Foundation models behind OpenAI-compatible APIs: the client, its cache and its accounting."""
