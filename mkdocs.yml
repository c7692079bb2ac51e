site_name: jaxmdp
site_description: JAX-vectorized environments and exact solvers for Markov decision processes
repo_url: https://github.com/jaxmdp/jaxmdp
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocs-jupyter:
      execute: false  # docs/hooks.py supplies executed copies (see "How these docs are built")
      include: ["notebooks/*.ipynb"]
      include_source: true
  - mkdocstrings:
      handlers:
        python:
          # docs/hooks.py links jaxmdp/ and envs/ (installed as jaxmdp.envs) into one tree here
          paths: [build/api-source]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: true
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
              returns_named_value: false
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The MDP type: mdp.md
  - Solvers and their guarantees: solvers.md
  - Environments: envs.md
  - Learners: learners.md
  - Policy gradients: policy-gradients.md
  - Bayesian RL: bayes.md
  - Sweeps: sweeps.md
  - POMDPs: pomdp.md
  - Task models: tasks.md
  - Several hosts: distributed.md
  - Files and other libraries: formats.md
  - Benchmarks: benchmarks.md
  - Notebooks:
      - Quickstart: notebooks/01_quickstart.ipynb
      - Sweeps: notebooks/02_sweeps.ipynb
      - Policy gradients: notebooks/03_policy_gradients.ipynb
      - MJX cart-pole: notebooks/04_cartpole_mjx.ipynb
      - Continuous control: notebooks/05_continuous_control.ipynb
      - Differentiable MDPs: notebooks/06_differentiable_mdps.ipynb
      - POMDPs: notebooks/07_pomdp.ipynb
  - API reference: reference/index.md
  - How these docs are built: about-these-docs.md
exclude_docs: |
  hooks.py
