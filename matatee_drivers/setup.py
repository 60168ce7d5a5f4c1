from setuptools import find_packages, setup

package_name = 'matatee_drivers'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='MA-TEE developers',
    maintainer_email='dev@matatee.invalid',
    description=open('package.xml').read().split('<description>')[1].split('</description>')[0],
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sensor_array_node = matatee_drivers.sensor_array_node:main',
            'imu_node = matatee_drivers.imu_node:main',
            'ur5_node = matatee_drivers.ur5_node:main',
            'recorder_node = matatee_drivers.recorder_node:main',
            'device_emulator = matatee_drivers.device_emulator:main',
        ],
    },
)
