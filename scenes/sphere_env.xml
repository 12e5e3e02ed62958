<!-- A sphere with a height-field bump (a seeded sine-and-dimple field) in the embedded default
     environment: reflection map R = reflect(-eye, N) in the shader; full environment
     illumination under Mitsuba. Poles on +-y (the to_world matrix maps Mitsuba's local z to y). -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <integrator type="path"><integer name="max_depth" value="3"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="256"/><integer name="height" value="256"/>
            <rfilter type="box"/></film>
    </sensor>
    <shape type="sphere">
        <transform name="to_world"><matrix value="0 -1 0 0  0 0 1 0  -1 0 0 0  0 0 0 1"/></transform>
        <bsdf type="bumpfit">
            <string name="procedural" value="sine(height=64, width=128, k_u=12, k_v=9)"/>
            <float name="scale" value="0.004"/>
            <float name="radius" value="1"/>
            <string name="normal_model" value="tangent"/>
            <string name="scheme" value="bicubic"/>
            <rgb name="albedo" value="0.3, 0.3, 0.35"/>
            <float name="ks" value="0.2"/>
            <float name="shininess" value="60"/>
            <float name="kr" value="0.5"/>
        </bsdf>
    </shape>
    <emitter type="envmap"><string name="filename" value="default_env.exr"/></emitter>
</scene>
