# openapi-python-client's configuration for this API's document:
#
#   openapi-python-client generate --path openapi.yaml --config openapi-python-client.yaml
#
# - The PNG plots come as bytes (the generator reads application/octet-stream as bytes and no
#   image/* type at all).
# - A field named D (the uncertainty set, in ControllerOut, GroundTruth, ParameterValues...) is
#   `d` in Python, the name the generated `from_dict` also gives its copy of the JSON object,
#   which `d = d.pop("D")` then overwrites (and every field read after it fails). The first hook
#   renames that copy `src`; the API's field stays D, the Python attribute `d`. The other two
#   are the generator's default hooks.
content_type_overrides:
  image/png: application/octet-stream
post_hooks:
  - >-
    python3 -c "import pathlib, re;
    [path.write_text(re.sub(r'\bd(?=\.pop\(|\.items\(\)| = dict\(src_dict\))|(?<=additional_properties = )d(?=\n)',
    'src', path.read_text())) for path in pathlib.Path('.').rglob('models/*.py')]"
  - ruff check . --fix-only --extend-select=I
  - ruff format .
