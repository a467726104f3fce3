from setuptools import find_packages, setup

with open("README.md", encoding="utf-8") as fh:
    long_description = fh.read()

setup(
    name="opencood-radar",
    version="0.1.0",
    description="4D imaging radar for OpenCOOD-style cooperative 3D detection under adverse weather",
    long_description=long_description,
    long_description_content_type="text/markdown",
    license="MIT",
    packages=find_packages(include=["opencood_radar", "opencood_radar.*"]),
    python_requires=">=3.9",
    install_requires=[
        "torch==2.13.0",
        "numpy",
        "pyyaml",
        "shapely",
        "matplotlib",
        "pypcd4",
        "miepython",
        "tqdm",
        "pillow",
    ],
    extras_require={
        "spconv": ["spconv"],
        # the real host; see scripts/install_opencood_host.sh for the fixes it needs on a fresh machine
        "opencood": ["opencoodx==0.1.19", "matplotlib<3.9", "numpy<2", "cython", "spconv==2.3.8"],
        "truckscenes": ["truckscenes-devkit>=1.2"],
        "test": ["pytest"],
    },
    entry_points={"console_scripts": ["opencood-radar=opencood_radar.tools.cli:main"]},
    include_package_data=True,
    # the hypes YAMLs ship inside the package (opencood_radar/hypes_yaml), found via importlib.resources
    package_data={"opencood_radar": ["hypes_yaml/*/*.yaml", "hypes_yaml/*.md"]},
)
