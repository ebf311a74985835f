<?xml version="1.0" encoding="utf-8"?>
<!-- A Veach-style MIS test scene written by hand in the form of Mitsuba 3's gallery scene:
     four Beckmann plates of increasing roughness (OBJ meshes with face normals), three
     analytic sphere lights of equal power, a dim environment, a tent filter. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="res_x" value="96"/>
    <default name="res_y" value="64"/>
    <integrator type="path"><integer name="max_depth" value="3"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world"><lookat origin="0, 6, 27.5" target="0, -1.5, 2.5" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res_x"/><integer name="height" value="$res_y"/>
            <rfilter type="tent"/>
        </film>
    </sensor>
    <bsdf type="diffuse" id="floor_bsdf"><rgb name="reflectance" value="0.4, 0.45, 0.4"/></bsdf>
    <shape type="obj">
        <string name="filename" value="veach/floor.obj"/>
        <boolean name="face_normals" value="true"/>
        <ref id="floor_bsdf"/>
    </shape>
    <shape type="obj">
        <string name="filename" value="veach/plate.obj"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world"><scale x="4" y="1" z="1.2"/><rotate x="1" angle="27"/><translate y="-3.2" z="4"/></transform>
        <bsdf type="roughconductor"><float name="alpha" value="0.005"/><rgb name="specular_reflectance" value="0.6, 0.8, 1.0"/></bsdf>
    </shape>
    <shape type="obj">
        <string name="filename" value="veach/plate.obj"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world"><scale x="4" y="1" z="1.2"/><rotate x="1" angle="22"/><translate y="-2.6" z="2.7"/></transform>
        <bsdf type="roughconductor"><float name="alpha" value="0.02"/><rgb name="specular_reflectance" value="0.6, 0.8, 1.0"/></bsdf>
    </shape>
    <shape type="obj">
        <string name="filename" value="veach/plate.obj"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world"><scale x="4" y="1" z="1.2"/><rotate x="1" angle="16"/><translate y="-2.0" z="1.4"/></transform>
        <bsdf type="roughconductor"><float name="alpha" value="0.05"/><rgb name="specular_reflectance" value="0.6, 0.8, 1.0"/></bsdf>
    </shape>
    <shape type="obj">
        <string name="filename" value="veach/plate.obj"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world"><scale x="4" y="1" z="1.2"/><rotate x="1" angle="8"/><translate y="-1.4" z="0.1"/></transform>
        <bsdf type="roughconductor"><float name="alpha" value="0.1"/><rgb name="specular_reflectance" value="0.6, 0.8, 1.0"/></bsdf>
    </shape>
    <bsdf type="diffuse" id="black"><rgb name="reflectance" value="0"/></bsdf>
    <shape type="sphere">
        <point name="center" x="-3.0" y="0" z="0"/><float name="radius" value="0.05"/>
        <emitter type="area"><rgb name="radiance" value="720"/></emitter><ref id="black"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="0" y="0" z="0"/><float name="radius" value="0.2"/>
        <emitter type="area"><rgb name="radiance" value="45"/></emitter><ref id="black"/>
    </shape>
    <shape type="sphere">
        <point name="center" x="3.0" y="0" z="0"/><float name="radius" value="0.6"/>
        <emitter type="area"><rgb name="radiance" value="5"/></emitter><ref id="black"/>
    </shape>
    <emitter type="constant"><rgb name="radiance" value="0.01"/></emitter>
</scene>
