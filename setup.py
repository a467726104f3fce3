from setuptools import find_namespace_packages, setup

with open("README.md", encoding="utf-8") as fh:
    long_description = fh.read()

setup(
    name="opencood-radar",
    version="0.2.0",
    description="4D imaging radar for OpenCOOD-style cooperative 3D detection under adverse weather",
    long_description=long_description,
    long_description_content_type="text/markdown",
    license="MIT",
    # namespace discovery so the YAML folders (opencood_radar/hypes_yaml/<group>/, data only) are packages too:
    # setuptools then ships their files without its "Package would be ignored" warnings
    packages=find_namespace_packages(include=["opencood_radar", "opencood_radar.*"], exclude=["*.__pycache__"]),
    python_requires=">=3.9",
    # why each one: docs/dependencies.md
    install_requires=[
        "torch==2.13.0",  # models, training; the CPU build installs here, a CUDA build of the same version on GPUs
        "numpy",          # data pipeline, voxeliser, weather physics
        "pyyaml",         # hypes YAMLs (OpenCOOD's format)
        "shapely",        # exact rotated-box IoU reference in the tests of the post-processor
        "matplotlib",     # figures, learning curves, BEV pictures and GIFs (Agg, headless)
        "pypcd4",         # PCD reading / writing (OPV2V, V2X-R, TruckScenes)
        "miepython",      # Mie extinction of rain drops and fog droplets (LISA-style weather)
        "numba",          # compiled voxeliser pass (also a dependency of miepython)
        "tqdm",           # progress bars
        "pillow",         # PNG / GIF I/O (cameras, pictures)
    ],
    extras_require={
        "spconv": ["spconv"],
        # the real host; see scripts/install_opencood_host.sh for the fixes it needs on a fresh machine
        "opencood": ["opencoodx==0.1.19", "matplotlib<3.9", "numpy<2", "cython", "spconv==2.3.8"],
        "truckscenes": ["truckscenes-devkit>=1.2"],
        # pytest-xdist: `make test` runs the suite on every core (docs/dependencies.md)
        "test": ["pytest", "pytest-xdist>=3.2"],
    },
    entry_points={"console_scripts": ["opencood-radar=opencood_radar.tools.cli:main"]},
    include_package_data=True,
    # the hypes YAMLs ship inside the package (opencood_radar/hypes_yaml), found via importlib.resources
    package_data={"opencood_radar": ["hypes_yaml/*/*.yaml", "hypes_yaml/*.md"]},
)
