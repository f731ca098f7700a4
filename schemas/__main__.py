"""``python -m schemas`` writes the JSON Schemas under schemas/json/."""

from . import export_json_schemas

if __name__ == "__main__":
    for path in export_json_schemas():
        print(path)
