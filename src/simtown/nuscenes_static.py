"""The fixed nuScenes v1.0 tables that simtown writes verbatim: category, attribute, visibility, sensor.

SOURCE: copied from ``/work/shared/data/nuscenes-mini-1sample/v1.0-mini/{category,attribute,
visibility,sensor}.json`` (the full tables of nuScenes v1.0-mini, via SysCV/vis4d-test-data;
nuScenes terms of use, CC BY-NC-SA 4.0). Tokens are the real nuScenes tokens, so category and
sensor tokens mean the same thing as in the real dataset.
"""

from __future__ import annotations

from typing import Final

CATEGORY_TABLE: Final[tuple[dict[str, str], ...]] = (
    {
        "token": "1fa93b757fc74fb197cdd60001ad8abf",
        "name": "human.pedestrian.adult",
        "description": "Adult subcategory.",
    },
    {
        "token": "b1c6de4c57f14a5383d9f963fbdcb5cb",
        "name": "human.pedestrian.child",
        "description": "Child subcategory.",
    },
    {
        "token": "b2d7c6c701254928a9e4d6aac9446d79",
        "name": "human.pedestrian.wheelchair",
        "description": "Wheelchairs. If a person is in the wheelchair, include in the annotation.",
    },
    {
        "token": "6a5888777ca14867a8aee3fe539b56c4",
        "name": "human.pedestrian.stroller",
        "description": "Strollers. If a person is in the stroller, include in the annotation.",
    },
    {
        "token": "403fede16c88426885dd73366f16c34a",
        "name": "human.pedestrian.personal_mobility",
        "description": "A small electric or self-propelled vehicle, e.g. skateboard, segway, or scooters, on which the person typically travels in a upright position. Driver and (if applicable) rider should be included in the bounding box along with the vehicle.",
    },
    {
        "token": "bb867e2064014279863c71a29b1eb381",
        "name": "human.pedestrian.police_officer",
        "description": "Police officer.",
    },
    {
        "token": "909f1237d34a49d6bdd27c2fe4581d79",
        "name": "human.pedestrian.construction_worker",
        "description": "Construction worker",
    },
    {
        "token": "63a94dfa99bb47529567cd90d3b58384",
        "name": "animal",
        "description": "All animals, e.g. cats, rats, dogs, deer, birds.",
    },
    {
        "token": "fd69059b62a3469fbaef25340c0eab7f",
        "name": "vehicle.car",
        "description": "Vehicle designed primarily for personal use, e.g. sedans, hatch-backs, wagons, vans, mini-vans, SUVs and jeeps. If the vehicle is designed to carry more than 10 people use vehicle.bus. If it is primarily designed to haul cargo use vehicle.truck. ",
    },
    {
        "token": "dfd26f200ade4d24b540184e16050022",
        "name": "vehicle.motorcycle",
        "description": "Gasoline or electric powered 2-wheeled vehicle designed to move rapidly (at the speed of standard cars) on the road surface. This category includes all motorcycles, vespas and scooters.",
    },
    {
        "token": "fc95c87b806f48f8a1faea2dcc2222a4",
        "name": "vehicle.bicycle",
        "description": "Human or electric powered 2-wheeled vehicle designed to travel at lower speeds either on road surface, sidewalks or bike paths.",
    },
    {
        "token": "003edbfb9ca849ee8a7496e9af3025d4",
        "name": "vehicle.bus.bendy",
        "description": "Bendy bus subcategory. Annotate each section of the bendy bus individually.",
    },
    {
        "token": "fedb11688db84088883945752e480c2c",
        "name": "vehicle.bus.rigid",
        "description": "Rigid bus subcategory.",
    },
    {
        "token": "6021b5187b924d64be64a702e5570edf",
        "name": "vehicle.truck",
        "description": "Vehicles primarily designed to haul cargo including pick-ups, lorrys, trucks and semi-tractors. Trailers hauled after a semi-tractor should be labeled as vehicle.trailer",
    },
    {
        "token": "5b3cd6f2bca64b83aa3d0008df87d0e4",
        "name": "vehicle.construction",
        "description": "Vehicles primarily designed for construction. Typically very slow moving or stationary. Cranes and extremities of construction vehicles are only included in annotations if they interfere with traffic. Trucks used to haul rocks or building materials are considered vehicle.truck rather than construction vehicles.",
    },
    {
        "token": "732cce86872640628788ff1bb81006d4",
        "name": "vehicle.emergency.ambulance",
        "description": "All types of ambulances.",
    },
    {
        "token": "7b2ff083a64e4d53809ae5d9be563504",
        "name": "vehicle.emergency.police",
        "description": "All types of police vehicles including police bicycles and motorcycles.",
    },
    {
        "token": "90d0f6f8e7c749149b1b6c3a029841a8",
        "name": "vehicle.trailer",
        "description": "Any vehicle trailer, both for trucks, cars and bikes.",
    },
    {
        "token": "653f7efbb9514ce7b81d44070d6208c1",
        "name": "movable_object.barrier",
        "description": "Temporary road barrier placed in the scene in order to redirect traffic. Commonly used at construction sites. This includes concrete barrier, metal barrier and water barrier. No fences.",
    },
    {
        "token": "85abebdccd4d46c7be428af5a6173947",
        "name": "movable_object.trafficcone",
        "description": "All types of traffic cone.",
    },
    {
        "token": "d772e4bae20f493f98e15a76518b31d7",
        "name": "movable_object.pushable_pullable",
        "description": "Objects that a pedestrian may push or pull. For example dolleys, wheel barrows, garbage-bins, or shopping carts.",
    },
    {
        "token": "063c5e7f638343d3a7230bc3641caf97",
        "name": "movable_object.debris",
        "description": "Movable object that is left on the driveable surface that is too large to be driven over safely, e.g tree branch, full trash bag etc.",
    },
    {
        "token": "0a30519ee16a4619b4f4acfe2d78fb55",
        "name": "static_object.bicycle_rack",
        "description": "Area or device intended to park or secure the bicycles in a row. It includes all the bikes parked in it and any empty slots that are intended for parking bikes.",
    },
)
ATTRIBUTE_TABLE: Final[tuple[dict[str, str], ...]] = (
    {
        "token": "cb5118da1ab342aa947717dc53544259",
        "name": "vehicle.moving",
        "description": "Vehicle is moving.",
    },
    {
        "token": "c3246a1e22a14fcb878aa61e69ae3329",
        "name": "vehicle.stopped",
        "description": "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move.",
    },
    {
        "token": "58aa28b1c2a54dc88e169808c07331e3",
        "name": "vehicle.parked",
        "description": "Vehicle is stationary (usually for longer duration) with no immediate intent to move.",
    },
    {
        "token": "a14936d865eb4216b396adae8cb3939c",
        "name": "cycle.with_rider",
        "description": "There is a rider on the bicycle or motorcycle.",
    },
    {
        "token": "5a655f9751944309a277276b8f473452",
        "name": "cycle.without_rider",
        "description": "There is NO rider on the bicycle or motorcycle.",
    },
    {
        "token": "03aa62109bf043afafdea7d875dd4f43",
        "name": "pedestrian.sitting_lying_down",
        "description": "The human is sitting or lying down.",
    },
    {
        "token": "4d8821270b4a47e3a8a300cbec48188e",
        "name": "pedestrian.standing",
        "description": "The human is standing.",
    },
    {
        "token": "ab83627ff28b465b85c427162dec722f",
        "name": "pedestrian.moving",
        "description": "The human is moving.",
    },
)
VISIBILITY_TABLE: Final[tuple[dict[str, str], ...]] = (
    {
        "description": "visibility of whole object is between 0 and 40%",
        "token": "1",
        "level": "v0-40",
    },
    {
        "description": "visibility of whole object is between 40 and 60%",
        "token": "2",
        "level": "v40-60",
    },
    {
        "description": "visibility of whole object is between 60 and 80%",
        "token": "3",
        "level": "v60-80",
    },
    {
        "description": "visibility of whole object is between 80 and 100%",
        "token": "4",
        "level": "v80-100",
    },
)
SENSOR_TABLE: Final[tuple[dict[str, str], ...]] = (
    {
        "token": "725903f5b62f56118f4094b46a4470d8",
        "channel": "CAM_FRONT",
        "modality": "camera",
    },
    {
        "token": "ce89d4f3050b5892b33b3d328c5e82a3",
        "channel": "CAM_BACK",
        "modality": "camera",
    },
    {
        "token": "a89643a5de885c6486df2232dc954da2",
        "channel": "CAM_BACK_LEFT",
        "modality": "camera",
    },
    {
        "token": "ec4b5d41840a509984f7ec36419d4c09",
        "channel": "CAM_FRONT_LEFT",
        "modality": "camera",
    },
    {
        "token": "2f7ad058f1ac5557bf321c7543758f43",
        "channel": "CAM_FRONT_RIGHT",
        "modality": "camera",
    },
    {
        "token": "ca7dba2ec9f95951bbe67246f7f2c3f7",
        "channel": "CAM_BACK_RIGHT",
        "modality": "camera",
    },
    {
        "token": "dc8b396651c05aedbb9cdaae573bb567",
        "channel": "LIDAR_TOP",
        "modality": "lidar",
    },
    {
        "token": "47fcd48f71d75e0da5c8c1704a9bfe0a",
        "channel": "RADAR_FRONT",
        "modality": "radar",
    },
    {
        "token": "232a6c4dc628532e81de1c57120876e9",
        "channel": "RADAR_FRONT_RIGHT",
        "modality": "radar",
    },
    {
        "token": "1f69f87a4e175e5ba1d03e2e6d9bcd27",
        "channel": "RADAR_FRONT_LEFT",
        "modality": "radar",
    },
    {
        "token": "df2d5b8be7be55cca33c8c92384f2266",
        "channel": "RADAR_BACK_LEFT",
        "modality": "radar",
    },
    {
        "token": "5c29dee2f70b528a817110173c2e71b9",
        "channel": "RADAR_BACK_RIGHT",
        "modality": "radar",
    },
)
