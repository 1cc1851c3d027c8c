"""ament_python package nanopos_control; node executables are discovered from nanopos_control/nodes/*_node.py."""
import pathlib

from setuptools import find_packages, setup

package_name = 'nanopos_control'
here = pathlib.Path(__file__).parent

# Every module <name>_node.py in nodes/ with a main() becomes the executable <name>,
# installed to lib/<pkg> so `ros2 run` and `nanopos run` find it.
console_scripts = [
    f"{path.stem[:-5]} = {package_name}.nodes.{path.stem}:main"
    for path in sorted((here / package_name / 'nodes').glob('*_node.py'))
]

data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
]
# Launch, parameter, experiment, preset and layout files ship in share/<pkg>/<folder>.
for folder in ('launch', 'config', 'experiments', 'presets', 'layouts', 'sweeps', 'imaging'):
    files = sorted(str(f.relative_to(here)) for f in (here / folder).glob('*') if f.is_file())
    if files:
        data_files.append((f'share/{package_name}/{folder}', files))

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={'': ['*.yaml', '*.json', '*.msg']},
    data_files=data_files,
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='nanopos maintainers',
    maintainer_email='maintainers@nanopos.dev',
    description=('Damping and tracking control laws, repetitive control, hysteresis compensation, '
                 'LTI analysis and tuning.'),
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={'console_scripts': console_scripts},
)
