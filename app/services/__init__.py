"""Service layer: the operations the API and the 3D scene share, each checked and audited."""
