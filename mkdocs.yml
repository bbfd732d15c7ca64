# The docs site: `mkdocs serve` to read it locally, `mkdocs build --strict` in `make test`.
site_name: sslnbv
site_description: SSL-NBV, self-supervised next-best-view planning for 3D plant reconstruction
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default
      primary: green

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight

# Every broken link, anchor or page left out of the nav is a warning, and --strict makes
# each warning fail the build.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  links:
    not_found: warn

nav:
  - Home: index.md
  - Using it:
      - Commands at a glance: commands.md
      - Command-line reference: cli.md
      - Your own sensor driver: sensor.md
      - Targeting an organ: semantic.md
      - Robot (ROS): robot.md
      - Running at scale: scale.md
      - Practical notes: practical.md
      - Reliability: reliability.md
  - The method:
      - The paper's protocol, as implemented: protocol.md
      - Deviations from the paper: deviations.md
      - Where things live: layers.md
      - File formats: dataset-format.md
      - References: references.md
  - Results:
      - Overview: results.md
      - IG labels: results/labels.md
      - Experiment S1: results/s1.md
      - Experiment S2: results/s2.md
      - Experiment RW: results/rw.md
      - Adaptation to a new crop: results/adaptation.md
      - Fruit-targeted SSL-NBV: results/semantic.md
      - Ray: results/ray.md
      - Minutes to competence: results/competence.md
