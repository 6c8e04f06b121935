"""The API's records (pydantic only): what requests carry and answers return. Shared by the HTTP
layer, the domain and the Python client; ranges and allowed values come from their one source
(``engine.params``, ``engine.scenes.presets``, ``service.store.states``)."""
