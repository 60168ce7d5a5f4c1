from glob import glob

from setuptools import find_packages, setup

package_name = 'matatee_core'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        # config/ of the repository, for installs away from the checkout.
        (
            'share/' + package_name + '/config',
            glob('../../config/*.yaml') + glob('../../config/*.csv'),
        ),
        ('share/' + package_name + '/config/scenarios', glob('../../config/scenarios/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='MA-TEE developers',
    maintainer_email='dev@matatee.invalid',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'matatee = matatee_core.cli.main:main',
        ],
    },
)
