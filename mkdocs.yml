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
  - Students:
      - The console: students/console.md
      - The lab's maths: students/lab-parts.md
      - Recordings: students/recordings.md
      - Foxglove: students/foxglove.md
  - Teaching assistants:
      - Running a class: tas/running-a-class.md
      - Calibrating a rig: tas/calibration.md
      - Checking the model: tas/identification.md
  - Lab admins:
      - Running the lab: admins/running-the-lab.md
      - Flying a real rig: admins/real-rig.md
      - Running a lab: admins/running-a-lab.md
      - The lobby: admins/lobby.md
      - Access control: admins/access-control.md
      - Camera: admins/camera.md
      - Backups, upgrades and logs: admins/backups-and-logs.md
  - Developers:
      - Layout: developers/layout.md
      - Bus contract: developers/bus.md
      - Plant I/O protocol: developers/plant-io.md
      - Safety: developers/safety.md
      - Simulator: developers/simulator.md
      - Tests: developers/tests.md
      - Benchmarks: developers/benchmarks.md
  - Reference:
      - Commands: reference/commands.md
      - Configuration entries: reference/configuration.md
      - Error codes: reference/error-codes.md
      - Rights on the bus: reference/rights.md
