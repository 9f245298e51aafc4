# Object categories (and `gsg query --mode llm`) through an OpenAI-compatible server.
# Works with OpenAI, Ollama (base_url http://localhost:11434/v1), vLLM, llama.cpp server.
# The key is read from the environment variable named here and never written to outputs.
# OPENAI_API_KEY=... gsg run --set llm.type=openai --set llm.model=gpt-4o
llm:
  type: openai
  base_url: https://api.openai.com/v1
  model: gpt-4o
  api_key_env: OPENAI_API_KEY
  timeout: 60.0
  max_retries: 3
  response_format: json_object
