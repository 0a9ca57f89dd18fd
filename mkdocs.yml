site_name: helilab
site_description: A remote lab console for the Quanser 3-DOF helicopter, as flown in NTNU's TTK4115
docs_dir: docs
strict: true
theme:
  name: material
  font: false                  # the lab's pages load nothing from outside
  features:
    - navigation.sections
    - navigation.top
    - search.highlight
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
validation:
  nav:
    omitted_files: warn        # strict: a page no one can reach fails the build
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
nav:
  - Home: index.md
  - Reference:
      - Commands: reference/commands.md
      - Configuration entries: reference/configuration.md
      - Error codes: reference/error-codes.md
      - Rights on the bus: reference/rights.md
