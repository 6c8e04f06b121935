"""The HTTP layer: the FastAPI app, its dependencies, the rules every request meets at the edge,
the error handlers, the OpenAPI touches and one thin router per resource. Routers parse, call
the domain (``service.domain``) and answer; they hold no domain logic."""
